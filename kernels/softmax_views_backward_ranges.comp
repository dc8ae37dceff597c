#version 450
// The softmax-over-views backward of softmax_views_backward.comp, for more views than
// one invocation may loop over (the loop limit in common.glsl): the host runs each
// phase over ranges [begin, end) of the views, in order:
//   dot:   s[q] = sum over the views of y * dy, added in view order as in one loop
//          (`resume`: from the previous range's s)
//   write: dx = y * (dy - s[q])
//! variant dot: DOT
//! variant write: WRITE
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Y { float y[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
#if defined(DOT)
layout(set = 0, binding = 2) buffer S { float s[]; };
#else
layout(set = 0, binding = 2) readonly buffer S { float s[]; };
layout(set = 0, binding = 3) writeonly buffer Dx { float dx[]; };
#endif
layout(push_constant) uniform Push { uint views; uint m; uint begin; uint end; uint resume; } p;

void main() {
    uint q = linear_index();
    if (q >= p.m) return;
#if defined(DOT)
    float acc = p.resume != 0 ? s[q] : 0.0;
    for (uint v = p.begin; v < p.end; ++v) acc += y[v * p.m + q] * dy[v * p.m + q];
    s[q] = acc;
#else
    float sq = s[q];
    for (uint v = p.begin; v < p.end; ++v) {
        uint e = v * p.m + q;
        dx[e] = y[e] * (dy[e] - sq);
    }
#endif
}
