#version 450
// Winograd F(2×2, 3×3) output transform (kernels/include/conv2d_winograd.glsl): each
// invocation takes four consecutive tiles of one output channel of one image (the four
// lanes of a vec4), reads their 16 products M as quads and writes each tile's 2×2
// outputs Aᵀ m A (+ bias) where they are inside the output, Aᵀ = [1 1 1 0; 0 1 −1 −1].
// Reads are texel fetches (on lavapipe one gather; a storage-buffer load is a loop
// over the lanes). Unrolled by macros, no arrays (llvmpipe keeps an array indexed in a
// loop in memory).
//! variant bias: HAS_BIAS
//! variant nobias: NO_BIAS
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform samplerBuffer M4;
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 2) readonly buffer B { float bias[]; };
#endif

// Aᵀ applied to four values a column (or row) apart.
#define AT(o0, o1, i0, i1, i2, i3) o0 = i0 + i1 + i2; o1 = i1 - i2 - i3;

void main() {
    uint quads = p.tiles_padded / 4;
    uint o = linear_index();
    if (o >= p.images * p.c_out * quads) return;
    uint q = o % quads;
    uint c = (o / quads) % p.c_out;
    uint b = o / (quads * p.c_out);
#define LOAD(i, j) vec4 m##i##j = texelFetch(M4, int(((b * 16 + 4 * i + j) * p.c_out + c) * quads + q));
#define LOAD_ROW(i) LOAD(i, 0) LOAD(i, 1) LOAD(i, 2) LOAD(i, 3)
    LOAD_ROW(0) LOAD_ROW(1) LOAD_ROW(2) LOAD_ROW(3)
    // s = Aᵀ m (rows r), then y = s A (columns).
#define COL(j) vec4 s0##j, s1##j; AT(s0##j, s1##j, m0##j, m1##j, m2##j, m3##j)
    COL(0) COL(1) COL(2) COL(3)
#ifdef HAS_BIAS
    float add = bias[c];
#else
    float add = 0.0;
#endif
#define ROW(r) vec4 y##r##0, y##r##1; AT(y##r##0, y##r##1, s##r##0, s##r##1, s##r##2, s##r##3) y##r##0 += add; y##r##1 += add;
    ROW(0) ROW(1)
    uint plane = ((p.n0 + b) * p.c_out + c) * p.ho * p.wo;
#define TILE(k) { \
        uint t = 4 * q + k; \
        uint oy = 2 * (t / p.tiles_w); \
        uint ox = 2 * (t % p.tiles_w); \
        uint at = plane + oy * p.wo + ox; \
        if (t < p.tiles) { \
            y[at] = y00[k]; \
            if (ox + 1 < p.wo) y[at + 1] = y01[k]; \
            if (oy + 1 < p.ho) { \
                y[at + p.wo] = y10[k]; \
                if (ox + 1 < p.wo) y[at + p.wo + 1] = y11[k]; \
            } \
        } }
    TILE(0) TILE(1) TILE(2) TILE(3)
}
