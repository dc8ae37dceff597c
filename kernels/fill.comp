#version 450
// dst[offset + i] = value for i < n. The value is passed as raw bits, so one kernel
// fills f32 and u32 tensors alike.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) writeonly buffer Dst { uint dst[]; };
layout(push_constant) uniform Push { uint n; uint value_bits; uint offset; } p;

void main() {
    uint i = linear_index();
    if (i < p.n) dst[p.offset + i] = p.value_bits;
}
