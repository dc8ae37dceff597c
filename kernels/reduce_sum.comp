#version 450
// One pass of a sum reduction: workgroup g sums src[g*CHUNK .. (g+1)*CHUNK) (clipped
// to n, CHUNK = WG_SIZE * ITEMS) into dst[dst_offset + g]; the `squares` variant sums
// squares (for gradient norms). The host repeats passes until one value is left. Each
// invocation first adds ITEMS strided values, then the workgroup sums pairwise.
//! variant plain: PLAIN
//! variant squares: SQUARES
#include "stats.glsl"  // common.glsl and workgroup_sum
// Values each invocation adds before the workgroup's tree (a specialization constant).
layout(constant_id = 0) const uint ITEMS = 4;
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Src { float src[]; };
layout(set = 0, binding = 1) writeonly buffer Dst { float dst[]; };
layout(push_constant) uniform Push { uint n; uint dst_offset; } p;

void main() {
    uint group = workgroup_index();
    uint base = group * (WG_SIZE * ITEMS);
    // Groups past the end (the 2-D grid rounds up) leave together: barrier() stays uniform.
    if (base >= p.n) return;
    float acc = 0.0;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * WG_SIZE + gl_LocalInvocationID.x;
        if (i < p.n) {
#if defined(SQUARES)
            acc = fma(src[i], src[i], acc);
#else
            acc += src[i];
#endif
        }
    }
    float total = workgroup_sum(acc);
    if (gl_LocalInvocationID.x == 0) dst[p.dst_offset + group] = total;
}
