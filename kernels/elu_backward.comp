#version 450
// ELU backward from the saved input: dx = dy for x > 0, dy * alpha * exp(x) otherwise.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Dx { float dx[]; };
layout(push_constant) uniform Push { uint n; float alpha; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float v = x[i];
    dx[i] = v > 0.0 ? dy[i] : dy[i] * p.alpha * exp(v);
}
