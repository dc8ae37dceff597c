#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d backward to the bias: dbias[o] = Σ_{b, oy, ox} dy[b, o, oy, ox]. One workgroup
// per output channel: strided sums, then a pairwise reduction in shared memory
// (deterministic, no atomics). dy is read through a texel view: on lavapipe a
// storage-buffer load that differs across lanes is a loop over the lanes, a texel
// fetch one gather.
#include "conv2d.glsl"
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) uniform textureBuffer DY;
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
        for (uint j = lid; j < hw; j += CONV_WG) acc += texelFetch(DY, int(plane + j)).x;
    }
    partial[lid] = acc;
    barrier();
    for (uint s = CONV_WG / 2; s > 0; s /= 2) {
        if (lid < s) partial[lid] += partial[lid + s];
        barrier();
    }
    if (lid == 0) dbias[o] = partial[0];
}
