#version 450
// dst[dst_offset + i] = src[src_offset + i] for i < n, on raw 32-bit words
// (f32 and u32 alike). Offsets let later ops copy channel blocks (concat, split).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Src { uint src[]; };
layout(set = 0, binding = 1) writeonly buffer Dst { uint dst[]; };
layout(push_constant) uniform Push { uint n; uint src_offset; uint dst_offset; } p;

void main() {
    uint i = linear_index();
    if (i < p.n) dst[p.dst_offset + i] = src[p.src_offset + i];
}
