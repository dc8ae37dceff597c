#version 450
// Winograd F(2×2, 3×3) weight transform (kernels/include/conv2d_winograd.glsl):
// U = G w Gᵀ, G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1], for each 3×3 weight w[o, ci] of the
// forward conv, written as the 1×1 conv's weight U[ξ][o][ci]. TRANSPOSED (the grad
// input, a conv of dy with the flipped weight and channels swapped) transforms w
// flipped in both axes and writes U[ξ][g·cin_g + ci][o mod cout_g]. An invocation
// takes the four weights of one quad of U's columns (ci, or o with TRANSPOSED;
// multiples of 4, src/ops/conv2d_winograd.rs checks) as vec4s and writes each
// position's as one vec4. Reads are texel fetches (on lavapipe one gather; a
// storage-buffer load is a loop over the lanes). Unrolled by macros, no arrays.
//! variant forward: FORWARD
//! variant t: TRANSPOSED
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform samplerBuffer W;
layout(set = 0, binding = 1) writeonly buffer U { vec4 u4[]; };

// G applied to three values a column (or row) apart.
#define G3(o0, o1, o2, o3, i0, i1, i2) o0 = i0; o1 = 0.5 * (i0 + i1 + i2); o2 = 0.5 * (i0 - i1 + i2); o3 = i2;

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
    // r = G g (rows a), then v = r Gᵀ (columns b).
#define COL(j) vec4 r0##j, r1##j, r2##j, r3##j; G3(r0##j, r1##j, r2##j, r3##j, g0##j, g1##j, g2##j)
    COL(0) COL(1) COL(2)
#define ROW(a) vec4 v##a##0, v##a##1, v##a##2, v##a##3; G3(v##a##0, v##a##1, v##a##2, v##a##3, r##a##0, r##a##1, r##a##2) \
    STORE(a, 0) STORE(a, 1) STORE(a, 2) STORE(a, 3)
#define STORE(a, b) u4[((4 * a + b) * rows + row) * quads + col_quad] = v##a##b;
    ROW(0) ROW(1) ROW(2) ROW(3)
}
