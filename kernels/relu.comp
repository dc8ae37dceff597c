#version 450
// ReLU: y = x for x > 0, 0 otherwise (a NaN gives 0).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint n; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float v = x[i];
    y[i] = v > 0.0 ? v : 0.0;
}
