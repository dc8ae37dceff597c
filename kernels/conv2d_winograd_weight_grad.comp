#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Adjoint of the Winograd weight transform (kernels/include/conv2d_winograd.glsl), for
// the grad weight: dw = Gᵀ dU G for each 3×3 weight w[o, ci] of the forward conv, from
// the gradient dU[ξ][o][ci] of its transformed weight (U's layout: the products' 1×1
// weight). An invocation takes one quad of input channels of one output channel
// (cin_g % 4 == 0) as vec4s and writes their nine taps.
//! variant f2: TILE=2
//! variant f4: TILE=4
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer DU4;
layout(set = 0, binding = 1) writeonly buffer DW { float dw[]; };

// O = Gᵀ I along a column or row x of I (F: COL_AT or ROW_AT): WIN values in, 3 out.
#if TILE == 2
// Gᵀ = [1 ½ ½ 0; 0 ½ −½ 0; 0 ½ ½ 1]
#define GT(O, I, F, x) \
    F(O, 0, x) = F(I, 0, x) + 0.5 * (F(I, 1, x) + F(I, 2, x)); \
    F(O, 1, x) = 0.5 * (F(I, 1, x) - F(I, 2, x)); \
    F(O, 2, x) = 0.5 * (F(I, 1, x) + F(I, 2, x)) + F(I, 3, x);
#else
// Gᵀ = [¼ −⅙ −⅙ 1/24 1/24 0; 0 −⅙ ⅙ 1/12 −1/12 0; 0 −⅙ −⅙ ⅙ ⅙ 1]
#define GT(O, I, F, x) \
    F(O, 0, x) = 0.25 * F(I, 0, x) - (F(I, 1, x) + F(I, 2, x)) / 6.0 + (F(I, 3, x) + F(I, 4, x)) / 24.0; \
    F(O, 1, x) = (F(I, 2, x) - F(I, 1, x)) / 6.0 + (F(I, 3, x) - F(I, 4, x)) / 12.0; \
    F(O, 2, x) = (F(I, 3, x) + F(I, 4, x) - F(I, 1, x) - F(I, 2, x)) / 6.0 + F(I, 5, x);
#endif
#define FOR_3(M) M(0) M(1) M(2)
#define ALL_3(M, A) M(A, 0) M(A, 1) M(A, 2)

void main() {
    uint quads = p.cin_g / 4;
    uint i = linear_index();
    if (i >= p.c_out * quads) return;
    uint cq = i % quads;
    uint o = i / quads;
#define LOAD(a, b) vec4 u##a##b = texelFetch(DU4, int(((WIN * a + b) * p.c_out + o) * quads + cq));
#define LOAD_ROW(a) ALL_WIN(LOAD, a)
    FOR_WIN(LOAD_ROW)
    // r = Gᵀ u (a column at a time), then t = r G (a row at a time): t[ky][kx].
#define DECLARE_R(b, k) vec4 r##k##b;
#define COL(b) ALL_3(DECLARE_R, b) GT(r, u, COL_AT, b)
    FOR_WIN(COL)
    uint first = (o * p.cin_g + 4 * cq) * 9;
#define DECLARE_T(k, l) vec4 t##k##l;
#define STORE(k, l) dw[first + 3 * k + l] = t##k##l.x; dw[first + 9 + 3 * k + l] = t##k##l.y; \
    dw[first + 18 + 3 * k + l] = t##k##l.z; dw[first + 27 + 3 * k + l] = t##k##l.w;
#define ROW(k) ALL_3(DECLARE_T, k) GT(t, r, ROW_AT, k) ALL_3(STORE, k)
    FOR_3(ROW)
}
