#version 450
// x[i] *= factor[index]: scaling by a value that lives on the device (no host round trip).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Factor { float factor[]; };
layout(push_constant) uniform Push { uint n; uint index; } p;

void main() {
    uint i = linear_index();
    if (i < p.n) x[i] *= factor[p.index];
}
