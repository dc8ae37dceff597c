#version 450
// Masked softmax over V candidate views: x, mask and y are [V, M] (M = N*H*W, view
// v's maps first). For each of the M positions q:
//   y[v,q] = exp(x[v,q] - m) / sum over kept u of exp(x[u,q] - m)   where mask[v,q] != 0,
//   y[v,q] = 0                                                        elsewhere,
// m = the largest kept score (for stability). A position with no kept view gives 0.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Mask { uint mask[]; };
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint views; uint m; } p;

void main() {
    uint q = linear_index();
    if (q >= p.m) return;
    bool any_kept = false;
    float top = 0.0;
    for (uint v = 0; v < p.views; ++v) {
        uint e = v * p.m + q;
        if (mask[e] != 0u) {
            top = any_kept ? max(top, x[e]) : x[e];
            any_kept = true;
        }
    }
    float total = 0.0;
    for (uint v = 0; v < p.views; ++v) {
        uint e = v * p.m + q;
        if (mask[e] != 0u) total += exp(x[e] - top);
    }
    for (uint v = 0; v < p.views; ++v) {
        uint e = v * p.m + q;
        y[e] = mask[e] != 0u ? exp(x[e] - top) / total : 0.0;
    }
}
