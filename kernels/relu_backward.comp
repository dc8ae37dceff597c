#version 450
// ReLU backward from the saved input: dx = dy for x > 0, 0 otherwise.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Dx { float dx[]; };
layout(push_constant) uniform Push { uint n; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    dx[i] = x[i] > 0.0 ? dy[i] : 0.0;
}
