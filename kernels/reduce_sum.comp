#version 450
// One pass of a sum reduction: workgroup g sums src[g*CHUNK .. (g+1)*CHUNK) (clipped
// to n, CHUNK = WG_SIZE * ITEMS) into dst[g]. The host repeats passes until one value is left. Each invocation
// first adds ITEMS strided values, then the workgroup reduces pairwise in shared
// memory, which keeps the rounding error growing like log(n), not n.
#include "common.glsl"
// Values each invocation adds before the shared-memory tree (a specialization constant).
layout(constant_id = 0) const uint ITEMS = 4;
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Src { float src[]; };
layout(set = 0, binding = 1) writeonly buffer Dst { float dst[]; };
layout(push_constant) uniform Push { uint n; } p;

shared float partial[WG_SIZE];

void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    uint base = group * (WG_SIZE * ITEMS);
    uint lid = gl_LocalInvocationID.x;
    // Groups past the end (the 2-D grid rounds up) leave together: barrier() stays uniform.
    if (base >= p.n) return;
    float acc = 0.0;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * WG_SIZE + lid;
        if (i < p.n) acc += src[i];
    }
    partial[lid] = acc;
    barrier();
    for (uint stride = WG_SIZE / 2; stride > 0; stride /= 2) {
        if (lid < stride) partial[lid] += partial[lid + stride];
        barrier();
    }
    if (lid == 0) dst[group] = partial[0];
}
