#version 450
// ELU: y = x for x > 0, alpha * (exp(x) - 1) otherwise.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint n; float alpha; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float v = x[i];
    y[i] = v > 0.0 ? v : p.alpha * (exp(v) - 1.0);
}
