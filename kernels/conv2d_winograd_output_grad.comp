#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Adjoint of the Winograd output transform (kernels/include/conv2d_winograd.glsl), for
// the grad weight: each invocation takes four consecutive tiles of one channel of dy of
// one image (the four lanes of a vec4), reads their TILE×TILE values (zero outside the
// output and for padding tiles, t ≥ tiles) and writes dM = A dy Aᵀ as WIN² quads in
// M's layout: the gradient of the products that the output transform Aᵀ M A read.
//! variant f2: TILE=2
//! variant f4: TILE=4
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer DY;
layout(set = 0, binding = 1) writeonly buffer DM { vec4 dm_out[]; };

// O = A I along a column or row x of I (F: COL_AT or ROW_AT): TILE values in, WIN out.
#if TILE == 2
// A = [1 0; 1 1; 1 −1; 0 −1]
#define A_(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x); \
    F(O, 1, x) = F(I, 0, x) + F(I, 1, x); \
    F(O, 2, x) = F(I, 0, x) - F(I, 1, x); \
    F(O, 3, x) = -F(I, 1, x);
#else
// A = [1 0 0 0; 1 1 1 1; 1 −1 1 −1; 1 2 4 8; 1 −2 4 −8; 0 0 0 1]
#define A_(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x); \
    F(O, 1, x) = F(I, 0, x) + F(I, 1, x) + F(I, 2, x) + F(I, 3, x); \
    F(O, 2, x) = F(I, 0, x) - F(I, 1, x) + F(I, 2, x) - F(I, 3, x); \
    F(O, 3, x) = F(I, 0, x) + 2.0 * F(I, 1, x) + 4.0 * F(I, 2, x) + 8.0 * F(I, 3, x); \
    F(O, 4, x) = F(I, 0, x) - 2.0 * F(I, 1, x) + 4.0 * F(I, 2, x) - 8.0 * F(I, 3, x); \
    F(O, 5, x) = F(I, 3, x);
#endif

void main() {
    uint quads = p.tiles_padded / 4;
    uint o = linear_index();
    if (o >= p.images * p.c_out * quads) return;
    uint q = o % quads;
    uint c = (o / quads) % p.c_out;
    uint b = o / (quads * p.c_out);
    uint plane = ((p.n0 + b) * p.c_out + c) * p.ho * p.wo;
    // Output origin of each of the four tiles (past the row's end for padding tiles).
#define ORIGIN(k) uint y0##k = TILE * ((4 * q + k) / p.tiles_w); \
    uint x0##k = 4 * q + k < p.tiles ? TILE * ((4 * q + k) % p.tiles_w) : p.wo;
    ORIGIN(0) ORIGIN(1) ORIGIN(2) ORIGIN(3)
#define AT(k, r, e) (y0##k + r < p.ho && x0##k + e < p.wo ? texelFetch(DY, int(plane + (y0##k + r) * p.wo + x0##k + e)).x : 0.0)
#define LOAD(r, e) vec4 g##r##e = vec4(AT(0, r, e), AT(1, r, e), AT(2, r, e), AT(3, r, e));
#define LOAD_ROW(r) ALL_TILE(LOAD, r)
    FOR_TILE(LOAD_ROW)
    // s = A g (a column at a time), then dm = s Aᵀ (a row at a time).
#define DECLARE_S(e, i) vec4 s##i##e;
#define COL(e) ALL_WIN(DECLARE_S, e) A_(s, g, COL_AT, e)
    FOR_TILE(COL)
#define DECLARE_M(i, j) vec4 m##i##j;
#define STORE(i, j) dm_out[((b * POSITIONS + WIN * i + j) * p.c_out + c) * quads + q] = m##i##j;
#define ROW(i) ALL_WIN(DECLARE_M, i) A_(m, s, ROW_AT, i) ALL_WIN(STORE, i)
    FOR_WIN(ROW)
}
