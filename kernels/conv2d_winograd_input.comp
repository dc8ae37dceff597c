#version 450
// Winograd F(2×2, 3×3) input transform (kernels/include/conv2d_winograd.glsl): each
// invocation takes four consecutive tiles of one channel of one image (the four lanes
// of a vec4), reads their 4×4 windows (zero outside the image) and writes
// V = Bᵀ d B as 16 quads, Bᵀ = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1]. Padding tiles
// (t ≥ tiles) get zeros. Reads are texel fetches (on lavapipe one gather; a
// storage-buffer load is a loop over the lanes). Unrolled by macros, no arrays
// (llvmpipe keeps an array indexed in a loop in memory).
#include "conv2d_winograd.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform samplerBuffer X;
layout(set = 0, binding = 1) writeonly buffer V { vec4 v4[]; };

// Bᵀ applied to four values a column (or row) apart.
#define BT(o0, o1, o2, o3, i0, i1, i2, i3) o0 = i0 - i2; o1 = i1 + i2; o2 = i2 - i1; o3 = i1 - i3;

void main() {
    uint quads = p.tiles_padded / 4;
    uint o = linear_index();
    if (o >= p.images * p.c_in * quads) return;
    uint q = o % quads;
    uint c = (o / quads) % p.c_in;
    uint b = o / (quads * p.c_in);
    uint plane = ((p.n0 + b) * p.c_in + c) * p.h * p.w;
    // Window origin of each of the four tiles (far outside for padding tiles).
#define ORIGIN(k) int y0##k = int(2 * ((4 * q + k) / p.tiles_w)) - int(p.padding); \
    int x0##k = 4 * q + k < p.tiles ? int(2 * ((4 * q + k) % p.tiles_w)) - int(p.padding) : -8;
    ORIGIN(0) ORIGIN(1) ORIGIN(2) ORIGIN(3)
#define AT(k, i, j) (y0##k + i >= 0 && y0##k + i < int(p.h) && x0##k + j >= 0 && x0##k + j < int(p.w) ? texelFetch(X, int(plane + uint(y0##k + i) * p.w + uint(x0##k + j))).x : 0.0)
#define LOAD(i, j) vec4 d##i##j = vec4(AT(0, i, j), AT(1, i, j), AT(2, i, j), AT(3, i, j));
#define LOAD_ROW(i) LOAD(i, 0) LOAD(i, 1) LOAD(i, 2) LOAD(i, 3)
    LOAD_ROW(0) LOAD_ROW(1) LOAD_ROW(2) LOAD_ROW(3)
    // r = Bᵀ d (rows a), then v = r B (columns).
#define COL(j) vec4 r0##j, r1##j, r2##j, r3##j; BT(r0##j, r1##j, r2##j, r3##j, d0##j, d1##j, d2##j, d3##j)
    COL(0) COL(1) COL(2) COL(3)
#define STORE(a, e) v4[((b * 16 + 4 * a + e) * p.c_in + c) * quads + q] = v##a##e;
#define ROW(a) vec4 v##a##0, v##a##1, v##a##2, v##a##3; BT(v##a##0, v##a##1, v##a##2, v##a##3, r##a##0, r##a##1, r##a##2, r##a##3) \
    STORE(a, 0) STORE(a, 1) STORE(a, 2) STORE(a, 3)
    ROW(0) ROW(1) ROW(2) ROW(3)
}
