#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Winograd input transform (kernels/include/conv2d_winograd.glsl): each invocation
// takes four consecutive tiles of one channel of one image (the four lanes of a vec4),
// reads their WIN×WIN windows (zero outside the image) and writes V = Bᵀ d B as WIN²
// quads. Padding tiles (t ≥ tiles) get zeros.
//! variant f2: TILE=2
//! variant f4: TILE=4
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer X;
layout(set = 0, binding = 1) writeonly buffer V { vec4 v_out[]; };

// O = Bᵀ I along a column or row x of I (F: COL_AT or ROW_AT).
#if TILE == 2
// Bᵀ = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1]
#define BT(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x) - F(I, 2, x); \
    F(O, 1, x) = F(I, 1, x) + F(I, 2, x); \
    F(O, 2, x) = F(I, 2, x) - F(I, 1, x); \
    F(O, 3, x) = F(I, 1, x) - F(I, 3, x);
#else
// Bᵀ = [4 0 −5 0 1 0; 0 −4 −4 1 1 0; 0 4 −4 −1 1 0; 0 −2 −1 2 1 0; 0 2 −1 −2 1 0; 0 4 0 −5 0 1]
#define BT(O, I, F, x) \
    F(O, 0, x) = 4.0 * F(I, 0, x) - 5.0 * F(I, 2, x) + F(I, 4, x); \
    F(O, 1, x) = F(I, 3, x) + F(I, 4, x) - 4.0 * (F(I, 1, x) + F(I, 2, x)); \
    F(O, 2, x) = 4.0 * (F(I, 1, x) - F(I, 2, x)) + F(I, 4, x) - F(I, 3, x); \
    F(O, 3, x) = 2.0 * (F(I, 3, x) - F(I, 1, x)) + F(I, 4, x) - F(I, 2, x); \
    F(O, 4, x) = 2.0 * (F(I, 1, x) - F(I, 3, x)) + F(I, 4, x) - F(I, 2, x); \
    F(O, 5, x) = 4.0 * F(I, 1, x) - 5.0 * F(I, 3, x) + F(I, 5, x);
#endif

void main() {
    uint quads = p.tiles_padded / 4;
    uint o = linear_index();
    if (o >= p.images * p.c_in * quads) return;
    uint q = o % quads;
    uint c = (o / quads) % p.c_in;
    uint b = o / (quads * p.c_in);
    uint plane = ((p.n0 + b) * p.c_in + c) * p.h * p.w;
    // Window origin of each of the four tiles (far outside for padding tiles).
#define ORIGIN(k) int y0##k = int(TILE * ((4 * q + k) / p.tiles_w)) - int(p.padding); \
    int x0##k = 4 * q + k < p.tiles ? int(TILE * ((4 * q + k) % p.tiles_w)) - int(p.padding) : -16;
    ORIGIN(0) ORIGIN(1) ORIGIN(2) ORIGIN(3)
#define AT(k, i, j) (y0##k + i >= 0 && y0##k + i < int(p.h) && x0##k + j >= 0 && x0##k + j < int(p.w) ? texelFetch(X, int(plane + uint(y0##k + i) * p.w + uint(x0##k + j))).x : 0.0)
#define LOAD(i, j) vec4 d##i##j = vec4(AT(0, i, j), AT(1, i, j), AT(2, i, j), AT(3, i, j));
#define LOAD_ROW(i) ALL_WIN(LOAD, i)
    FOR_WIN(LOAD_ROW)
    // r = Bᵀ d (a column at a time), then v = r B (a row at a time).
#define DECLARE_R(j, a) vec4 r##a##j;
#define COL(j) ALL_WIN(DECLARE_R, j) BT(r, d, COL_AT, j)
    FOR_WIN(COL)
#define DECLARE_V(a, e) vec4 v##a##e;
#define STORE(a, e) v_out[((b * POSITIONS + WIN * a + e) * p.c_in + c) * quads + q] = v##a##e;
#define ROW(a) ALL_WIN(DECLARE_V, a) BT(v, r, ROW_AT, a) ALL_WIN(STORE, a)
    FOR_WIN(ROW)
}
