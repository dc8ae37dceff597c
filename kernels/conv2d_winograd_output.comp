#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Winograd output transform (kernels/include/conv2d_winograd.glsl): each invocation
// takes four consecutive tiles of one output channel of one image (the four lanes of a
// vec4), reads their WIN² products M as quads and writes each tile's TILE×TILE outputs
// Aᵀ m A (+ bias) where they are inside the output.
//! variant bias_f2: HAS_BIAS TILE=2
//! variant nobias_f2: NO_BIAS TILE=2
//! variant bias_f4: HAS_BIAS TILE=4
//! variant nobias_f4: NO_BIAS TILE=4
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer M4;
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 2) readonly buffer B { float bias[]; };
#endif

// O = Aᵀ I along a column or row x of I (F: COL_AT or ROW_AT).
#if TILE == 2
// Aᵀ = [1 1 1 0; 0 1 −1 −1]
#define AT(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x) + F(I, 1, x) + F(I, 2, x); \
    F(O, 1, x) = F(I, 1, x) - F(I, 2, x) - F(I, 3, x);
#else
// Aᵀ = [1 1 1 1 1 0; 0 1 −1 2 −2 0; 0 1 1 4 4 0; 0 1 −1 8 −8 1]
#define AT(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x) + F(I, 1, x) + F(I, 2, x) + F(I, 3, x) + F(I, 4, x); \
    F(O, 1, x) = F(I, 1, x) - F(I, 2, x) + 2.0 * (F(I, 3, x) - F(I, 4, x)); \
    F(O, 2, x) = F(I, 1, x) + F(I, 2, x) + 4.0 * (F(I, 3, x) + F(I, 4, x)); \
    F(O, 3, x) = F(I, 1, x) - F(I, 2, x) + 8.0 * (F(I, 3, x) - F(I, 4, x)) + F(I, 5, x);
#endif

void main() {
    uint quads = p.tiles_padded / 4;
    uint o = linear_index();
    if (o >= p.images * p.c_out * quads) return;
    uint q = o % quads;
    uint c = (o / quads) % p.c_out;
    uint b = o / (quads * p.c_out);
#define LOAD(i, j) vec4 m##i##j = texelFetch(M4, int(((b * POSITIONS + WIN * i + j) * p.c_out + c) * quads + q));
#define LOAD_ROW(i) ALL_WIN(LOAD, i)
    FOR_WIN(LOAD_ROW)
    // s = Aᵀ m (a column at a time), then y = s A (a row at a time), + bias.
#define DECLARE_S(j, r) vec4 s##r##j;
#define COL(j) ALL_TILE(DECLARE_S, j) AT(s, m, COL_AT, j)
    FOR_WIN(COL)
#ifdef HAS_BIAS
    float add = bias[c];
#else
    float add = 0.0;
#endif
#define DECLARE_Y(r, e) vec4 y##r##e;
#define ADD(r, e) y##r##e += add;
#define ROW(r) ALL_TILE(DECLARE_Y, r) AT(y, s, ROW_AT, r) ALL_TILE(ADD, r)
    FOR_TILE(ROW)
    uint plane = ((p.n0 + b) * p.c_out + c) * p.ho * p.wo;
    // Tile 4q + k's outputs inside the image.
#define PUT(r, e) if (oy + r < p.ho && ox + e < p.wo) y[at + r * p.wo + e] = y##r##e[k];
#define PUT_ROW(r) ALL_TILE(PUT, r)
#define TILE_OUT(K) { \
        const uint k = K; \
        uint t = 4 * q + k; \
        uint oy = TILE * (t / p.tiles_w); \
        uint ox = TILE * (t % p.tiles_w); \
        uint at = plane + oy * p.wo + ox; \
        if (t < p.tiles) { FOR_TILE(PUT_ROW) } }
    TILE_OUT(0) TILE_OUT(1) TILE_OUT(2) TILE_OUT(3)
}
