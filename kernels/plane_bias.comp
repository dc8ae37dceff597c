#version 450
// One bias per plane: y[n, c, p] = x[n, c, p] + b[n, c] for x [N, C, H, W] and
// b [N, C] (element i of x is in plane i / hw).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer B { float b[]; };
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint n; uint hw; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    y[i] = x[i] + b[i / p.hw];
}
