#version 450
// conv2d backward to the bias: dbias[o] = Σ_{b, oy, ox} dy[b, o, oy, ox]. One workgroup
// per output channel: strided sums, then a pairwise reduction in shared memory
// (deterministic, no atomics).
#include "conv2d.glsl"
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) readonly buffer DY { float dy[]; };
layout(set = 0, binding = 1) writeonly buffer DB { float dbias[]; };

shared float partial[CONV_WG];

void main() {
    uint o = workgroup_index();
    uint lid = gl_LocalInvocationID.x;
    if (o >= p.c_out) return;
    uint hw = p.ho * p.wo;
    float acc = 0.0;
    for (uint b = 0; b < p.n; ++b) {
        uint plane = (b * p.c_out + o) * hw;
        for (uint j = lid; j < hw; j += CONV_WG) acc += dy[plane + j];
    }
    partial[lid] = acc;
    barrier();
    for (uint s = CONV_WG / 2; s > 0; s /= 2) {
        if (lid < s) partial[lid] += partial[lid + s];
        barrier();
    }
    if (lid == 0) dbias[o] = partial[0];
}
