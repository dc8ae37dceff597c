#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Winograd weight transform (kernels/include/conv2d_winograd.glsl): U = G w Gᵀ for
// each 3×3 weight w[o, ci] of the forward conv, written as the 1×1 conv's weight
// U[ξ][o][ci]. TRANSPOSED (the grad input, a conv of dy with the flipped weight and
// channels swapped) transforms w flipped in both axes and writes
// U[ξ][g·cin_g + ci][o mod cout_g]. An invocation takes the four weights of one quad
// of U's columns (ci, or o with TRANSPOSED; multiples of 4, src/ops/conv2d_winograd.rs
// checks) as vec4s and writes each position's as one vec4.
//! variant forward_f2: FORWARD TILE=2
//! variant t_f2: TRANSPOSED TILE=2
//! variant forward_f4: FORWARD TILE=4
//! variant t_f4: TRANSPOSED TILE=4
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer W;
layout(set = 0, binding = 1) writeonly buffer U { vec4 u4[]; };

// O = G I along a column or row x of I (F: COL_AT or ROW_AT), I of 3 values.
#if TILE == 2
// G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1]
#define G3(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x); \
    F(O, 1, x) = 0.5 * (F(I, 0, x) + F(I, 1, x) + F(I, 2, x)); \
    F(O, 2, x) = 0.5 * (F(I, 0, x) - F(I, 1, x) + F(I, 2, x)); \
    F(O, 3, x) = F(I, 2, x);
#else
// G = [¼ 0 0; −⅙ −⅙ −⅙; −⅙ ⅙ −⅙; 1/24 1/12 ⅙; 1/24 −1/12 ⅙; 0 0 1]
#define G3(O, I, F, x) \
    F(O, 0, x) = 0.25 * F(I, 0, x); \
    F(O, 1, x) = -(F(I, 0, x) + F(I, 1, x) + F(I, 2, x)) / 6.0; \
    F(O, 2, x) = -(F(I, 0, x) - F(I, 1, x) + F(I, 2, x)) / 6.0; \
    F(O, 3, x) = F(I, 0, x) / 24.0 + F(I, 1, x) / 12.0 + F(I, 2, x) / 6.0; \
    F(O, 4, x) = F(I, 0, x) / 24.0 - F(I, 1, x) / 12.0 + F(I, 2, x) / 6.0; \
    F(O, 5, x) = F(I, 2, x);
#endif

void main() {
    uint i = linear_index();
#ifdef TRANSPOSED
    // Quads of output channels of a group (cout_g % 4 == 0), for each input channel.
    uint quads = p.cout_g / 4;
    if (i >= p.c_out / 4 * p.cin_g) return;
    uint oq = i % quads;
    uint ci = (i / quads) % p.cin_g;
    uint g = i / (quads * p.cin_g);
    uint o0 = g * p.cout_g + 4 * oq;
    // Tap (ky, kx) of w[o0 + k, ci], flipped.
#define WEIGHT(k, ky, kx) texelFetch(W, int(((o0 + k) * p.cin_g + ci) * 9 + 8 - (3 * ky + kx))).x
    uint row = g * p.cin_g + ci;
    uint rows = p.c_in;
    uint col_quad = oq;
#else
    // Quads of input channels (cin_g % 4 == 0), for each output channel.
    uint quads = p.cin_g / 4;
    if (i >= p.c_out * quads) return;
    uint cq = i % quads;
    uint o = i / quads;
#define WEIGHT(k, ky, kx) texelFetch(W, int((o * p.cin_g + 4 * cq + k) * 9 + 3 * ky + kx)).x
    uint row = o;
    uint rows = p.c_out;
    uint col_quad = cq;
#endif
#define LOAD(ky, kx) vec4 g##ky##kx = vec4(WEIGHT(0, ky, kx), WEIGHT(1, ky, kx), WEIGHT(2, ky, kx), WEIGHT(3, ky, kx));
    LOAD(0, 0) LOAD(0, 1) LOAD(0, 2) LOAD(1, 0) LOAD(1, 1) LOAD(1, 2) LOAD(2, 0) LOAD(2, 1) LOAD(2, 2)
    // r = G g (a column of the 3×3 at a time), then v = r Gᵀ (a row at a time).
#define DECLARE_R(j, a) vec4 r##a##j;
#define COL(j) ALL_WIN(DECLARE_R, j) G3(r, g, COL_AT, j)
    COL(0) COL(1) COL(2)
#define DECLARE_V(a, b) vec4 v##a##b;
#define STORE(a, b) u4[((WIN * a + b) * rows + row) * quads + col_quad] = v##a##b;
#define ROW(a) ALL_WIN(DECLARE_V, a) G3(v, r, ROW_AT, a) ALL_WIN(STORE, a)
    FOR_WIN(ROW)
}
