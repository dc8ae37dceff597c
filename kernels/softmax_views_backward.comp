#version 450
// Backward of the masked softmax over views, from its output y ([V, M], 0 where
// masked): dx[v,q] = y[v,q] * (dy[v,q] - sum over u of y[u,q] * dy[u,q]). Masked
// entries and positions with no kept view get 0, because their y is 0.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Y { float y[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Dx { float dx[]; };
layout(push_constant) uniform Push { uint views; uint m; } p;

void main() {
    uint q = linear_index();
    if (q >= p.m) return;
    float s = 0.0;
    for (uint v = 0; v < p.views; ++v) s += y[v * p.m + q] * dy[v * p.m + q];
    for (uint v = 0; v < p.views; ++v) {
        uint e = v * p.m + q;
        dx[e] = y[e] * (dy[e] - s);
    }
}
