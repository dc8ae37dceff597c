#version 450
// Strided block copy, the kernel of channel concat and split: for every view n < N and
// i < block,
//   dst[dst_offset + n*dst_stride + i] = src[src_offset + n*src_stride + i].
// Concat copies each part (block = C_part*H*W, src_stride = block) into its channel slot
// of the output (dst_stride = C_total*H*W, dst_offset = channel offset*H*W); split does
// the reverse. Raw 32-bit words: f32 and u32 alike. The quads variant moves four words
// an invocation where every block, offset and stride is whole quads (all counted in
// quads then), as copy.comp's does.
//! variant words: WORDS
//! variant quads: QUADS
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

#if defined(QUADS)
#define WORD uvec4
#else
#define WORD uint
#endif
layout(set = 0, binding = 0) readonly buffer Src { WORD src[]; };
layout(set = 0, binding = 1) writeonly buffer Dst { WORD dst[]; };
layout(push_constant) uniform Push {
    uint total;  // N * block
    uint block;
    uint src_offset;
    uint src_stride;
    uint dst_offset;
    uint dst_stride;
} p;

void main() {
    uint t = linear_index();
    if (t >= p.total) return;
    uint n = t / p.block;
    uint i = t - n * p.block;
    dst[p.dst_offset + n * p.dst_stride + i] = src[p.src_offset + n * p.src_stride + i];
}
