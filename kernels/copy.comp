#version 450
// dst[dst_offset + i] = src[src_offset + i] for i < n, on raw 32-bit words
// (f32 and u32 alike). Offsets let later ops copy channel blocks (concat, split).
// The quads variant moves four words an invocation (n and the offsets count quads):
// on lavapipe every storage load and store runs lane by lane, so a 16-byte access
// costs about what a 4-byte one does. Storage buffers, not texel views: a float view
// may flush the denormal bit patterns that small u32 values are.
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
layout(push_constant) uniform Push { uint n; uint src_offset; uint dst_offset; } p;

void main() {
    uint i = linear_index();
    if (i < p.n) dst[p.dst_offset + i] = src[p.src_offset + i];
}
