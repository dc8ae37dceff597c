#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d forward for kernels up to 3×3 without dilation, as conv2d_sg.comp (output
// channels on subgroup lanes, input windows broadcast with subgroupShuffle) but a
// cluster computes OUT_ROWS output rows × PX pixels × LANES·CPL channels, and holds a
// lane's weights of one input channel (CPL·kh·kw) in registers: each weight loaded is
// used for OUT_ROWS·PX pixels and each input row window for every output row it meets.
// On lavapipe the loads (gathers) cost about 30 multiply-adds each; this halves them
// (3×3 32→32 at 48×144: 31 → 55 GFLOP/s). Subgroup rules as in conv2d_sg.comp.
//! variant p16c2_bias: HAS_BIAS PX=16 CPL=2
//! variant p16c2_nobias: PX=16 CPL=2
//! variant p16c4_bias: HAS_BIAS PX=16 CPL=4
//! variant p16c4_nobias: PX=16 CPL=4
//! variant p16c3_bias: HAS_BIAS PX=16 CPL=3
//! variant p16c3_nobias: PX=16 CPL=3
//! variant q16c2_bias: HAS_BIAS PX=16 CPL=2 QUADS
//! variant q16c2_nobias: PX=16 CPL=2 QUADS
//! variant q16c4_bias: HAS_BIAS PX=16 CPL=4 QUADS
//! variant q16c4_nobias: PX=16 CPL=4 QUADS
//! variant q16c3_bias: HAS_BIAS PX=16 CPL=3 QUADS
//! variant q16c3_nobias: PX=16 CPL=3 QUADS
//! variant t16c2: TRANSPOSED PX=16 CPL=2
//! variant t16c3: TRANSPOSED PX=16 CPL=3
//! variant t16c4: TRANSPOSED PX=16 CPL=4
//! variant t32c2: TRANSPOSED PX=32 CPL=2
//! variant t32c3: TRANSPOSED PX=32 CPL=3
//! variant t32c4: TRANSPOSED PX=32 CPL=4
//! variant tq16c2: TRANSPOSED PX=16 CPL=2 QUADS
//! variant tq16c3: TRANSPOSED PX=16 CPL=3 QUADS
//! variant tq16c4: TRANSPOSED PX=16 CPL=4 QUADS
//! variant tq32c2: TRANSPOSED PX=32 CPL=2 QUADS
//! variant tq32c3: TRANSPOSED PX=32 CPL=3 QUADS
//! variant tq32c4: TRANSPOSED PX=32 CPL=4 QUADS
// TRANSPOSED: the stride-1 grad-input of a conv as this forward (as in conv2d_sg.comp):
// x is dy, y is dx, the push constants describe the transposed conv, and the weight is
// the forward's, read as w'[c, o, ky, kx] = w[o, c, kh − 1 − ky, kw − 1 − kx].
// Tiles of 32 pixels are transposed only: a stride-2 conv's grad input reads an input
// upsampled by 2, whose zeros leave a quarter of the multiply-adds per weight loaded,
// so its tiles take twice the pixels (src/ops/conv2d.rs says where).
// QUADS: input rows of whole quads (w % 4 == 0) read four floats a fetch (an
// R32G32B32A32 view): a window of 16 pixels is one fetch a lane at stride 1 (21 floats
// from its quad's start), two at stride 2 (36), instead of 3 and 5. X_SHIFT is the
// first float read within its quad: (−padding) mod 4, as tiles start at multiples of
// 16 columns (with UPSAMPLE 2, of the real window: (−(padding + PARITY)/2) mod 4), so
// which quad, lane and component hold an element is known at compile time.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#include "conv2d.glsl"
#define LANES 8
#define OUT_ROWS 2
#define XR_MAX 9
#define K_MAX 3
layout(constant_id = 0) const uint KH = 3;
layout(constant_id = 1) const uint KW = 3;
layout(constant_id = 2) const uint STRIDE = 1;
layout(constant_id = 3) const uint SUBGROUP_IS_CLUSTER = 0;
// The input read as upsampled by UPSAMPLE (the grad-input of a strided conv: virtual
// position v holds x[v / UPSAMPLE] where UPSAMPLE divides v, zero elsewhere). With
// UPSAMPLE 2, PARITY is the padding's parity: tiles start at even rows and columns, so
// which input rows and window elements are zeros is known at compile time, and they
// are left out.
layout(constant_id = 4) const uint UPSAMPLE = 1;
layout(constant_id = 5) const uint PARITY = 0;
layout(local_size_x = CONV_WG) in;

#ifdef QUADS
layout(constant_id = 6) const uint X_SHIFT = 0;
layout(set = 0, binding = 0) uniform textureBuffer X4;
#define WINDOW_T vec4
#else
layout(set = 0, binding = 0) uniform textureBuffer X;
#define WINDOW_T float
#endif
layout(set = 0, binding = 1) uniform textureBuffer Wt;
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 3) readonly buffer B { float bias[]; };
#endif

#if CPL == 2
#define FOR_J(M, A, B, C) M(0, A, B, C) M(1, A, B, C)
#elif CPL == 3
#define FOR_J(M, A, B, C) M(0, A, B, C) M(1, A, B, C) M(2, A, B, C)
#else
#define FOR_J(M, A, B, C) M(0, A, B, C) M(1, A, B, C) M(2, A, B, C) M(3, A, B, C)
#endif
#define REP8(M, A, B, Q0) M(A, B, Q0) M(A, B, Q0 + 1) M(A, B, Q0 + 2) M(A, B, Q0 + 3) M(A, B, Q0 + 4) M(A, B, Q0 + 5) M(A, B, Q0 + 6) M(A, B, Q0 + 7)
#if PX == 16
#define REP_PX(M, A, B) REP8(M, A, B, 0) REP8(M, A, B, 8)
#elif PX == 32
#define REP_PX(M, A, B) REP8(M, A, B, 0) REP8(M, A, B, 8) REP8(M, A, B, 16) REP8(M, A, B, 24)
#else
#error "PX is 16 or 32"
#endif
#define REP_K(M, A) M(A, 0) M(A, 1) M(A, 2)
#define REP_K2(M, A) M(A, 0) M(A, 1) M(A, 2)
// Input row RI (of (OUT_ROWS − 1)·stride + kh ≤ IN_ROWS_MAX) feeds output row JR
// through kernel row RI − JR·stride.
#define IN_ROWS_MAX 5

// acc##J[JR * PX + Q]: channel J, output row JR, pixel Q; wk##J[KY * K_MAX + KX].
#ifdef TRANSPOSED
#define LOADW1(J, KY, KX, U) wk##J[(KY) * K_MAX + (KX)] = texelFetch(Wt, int(wbase##J + taps - 1 - (KY) * kw - (KX))).x;
#else
#define LOADW1(J, KY, KX, U) wk##J[(KY) * K_MAX + (KX)] = texelFetch(Wt, int(wbase##J + (KY) * kw + (KX))).x;
#endif
#define LOADW_KX(KY, KX) if (KY < kh && KX < kw) { FOR_J(LOADW1, KY, KX, 0) }
#define LOADW_KY(U, KY) REP_K2(LOADW_KX, KY)
// Tap (KY, KX) of output pixel (JR, Q) is live: inside the kernel, and with UPSAMPLE 2
// on an input row and column that are not zeros (known at compile time).
#define LIVE(JR, Q, KY, KX) (KY < kh && KX < kw \
        && (up != 2 || (((JR) * stride + KY + parity) % 2 == 0 && ((Q) * stride + KX) % 2 == parity)))
#define FMA1(J, T, KY, KX) acc##J[T] += wk##J[KY * K_MAX + KX] * xv;
#ifdef QUADS
// Element J of those read: float (X_SHIFT + J) % 4 of quad k = (X_SHIFT + J) / 4, which
// lane k % LANES of slice k / LANES holds.
#define WINDOW_AT(R, J) subgroupShuffle(xr[(R) * XR_MAX + (X_SHIFT + (J)) / (4 * LANES)][(X_SHIFT + (J)) % 4], first + (X_SHIFT + (J)) / 4 % LANES)
#else
#define WINDOW_AT(R, J) subgroupShuffle(xr[(R) * XR_MAX + (J) / LANES], first + (J) % LANES)
#endif
#define TAP(JR, Q, KY, KX) if (LIVE(JR, Q, KY, KX)) { uint e = (Q) * stride + KX, j = up == 2 ? (e + parity) / 2 : e; \
        float xv = WINDOW_AT((JR) * stride + KY, j); \
        FOR_J(FMA1, (JR) * PX + (Q), KY, KX) }
// Every tap of one output pixel before the next pixel: llvmpipe keeps the accumulators
// in memory, so each is loaded and stored once for its up to 9 multiply-adds, and the
// channels' sums are independent chains (order ky, kx as before: the same sums).
#define PIXEL(JR, U, Q) { \
        TAP(JR, Q, 0, 0) TAP(JR, Q, 0, 1) TAP(JR, Q, 0, 2) \
        TAP(JR, Q, 1, 0) TAP(JR, Q, 1, 1) TAP(JR, Q, 1, 2) \
        TAP(JR, Q, 2, 0) TAP(JR, Q, 2, 1) TAP(JR, Q, 2, 2) }
#ifdef QUADS
// Quad q of the row (whole quads: inside the row or outside it).
#define SLICE(RI, S) if (S < slices) { \
        int q = (x0 - int(X_SHIFT)) / 4 + int(S * LANES + lane); \
        vec4 v = texelFetch(X4, int(xrow / 4 + uint(clamp(q, 0, int(p.w / 4) - 1)))); \
        xr[(RI) * XR_MAX + S] = row_in && q >= 0 && q < int(p.w / 4) ? v : vec4(0.0); }
#else
#define SLICE(RI, S) if (S < slices) { \
        int ix = x0 + int(S * LANES + lane); \
        float v = texelFetch(X, int(xrow + min(uint(max(ix, 0)), p.w - 1))).x; \
        xr[(RI) * XR_MAX + S] = mix(0.0, v, row_in && ix >= 0 && ix < int(p.w)); }
#endif
// Input row RI's window, where an output row reads it (not a zero row of UPSAMPLE 2).
#define IN_ROW(RI) if (RI < in_rows && (up != 2 || (RI + parity) % 2 == 0)) { \
        int iy = iy0 + int(RI); \
        uint vy = uint(max(iy, 0)); \
        bool row_in = iy >= 0 && vy % up == 0 && vy / up < p.h; \
        uint xrow = (xplane + min(vy / up, p.h - 1)) * p.w; \
        SLICE(RI, 0) SLICE(RI, 1) SLICE(RI, 2) SLICE(RI, 3) SLICE(RI, 4) SLICE(RI, 5) SLICE(RI, 6) SLICE(RI, 7) SLICE(RI, 8) }

#define ZERO1(J, T, Q, U) acc##J[T + (Q)] = 0.0;
#define ZERO_Q(T, U, Q) FOR_J(ZERO1, T, Q, 0)
#define PUT1(J, T, Q, JR) if (in##J && ox0 + (Q) < p.wo && oy + JR < p.ho) y[yrow##J + (JR) * p.wo + ox0 + (Q)] = acc##J[T + (Q)] + add##J;
#define PUT_Q0(T, U, Q) FOR_J(PUT1, T, Q, 0)
#define PUT_Q1(T, U, Q) FOR_J(PUT1, T, Q, 1)

void main() {
    uint kh = KH, kw = KW, stride = STRIDE, whole = SUBGROUP_IS_CLUSTER, up = UPSAMPLE, parity = PARITY;
    uint px = PX, cpl = CPL;
    uint window = (px - 1) * stride + kw;
    // With UPSAMPLE 2 only the window's real elements are read: element e of the
    // upsampled window (real where e % 2 == PARITY) is x[x0 + (e + PARITY) / 2].
    uint reads = up == 2 ? (window + parity + 1) / 2 : window;
#ifdef QUADS
    uint slices = div_up(div_up(X_SHIFT + reads, 4), LANES);
#else
    uint slices = div_up(reads, LANES);
#endif
    uint in_rows = (OUT_ROWS - 1) * stride + kh;

    uint lane = gl_SubgroupInvocationID % LANES;
    uint first = whole == LANES ? 0 : gl_SubgroupInvocationID - lane;
    uint cluster = gl_SubgroupID * (gl_SubgroupSize / LANES) + gl_SubgroupInvocationID / LANES;
    uint t = workgroup_index() * (CONV_WG / LANES) + cluster;
    uint wblocks = div_up(p.wo, px);
    uint hblocks = div_up(p.ho, OUT_ROWS);
    uint cblocks = div_up(p.cout_g, LANES * cpl);
    bool live = t < p.n * p.groups * cblocks * hblocks * wblocks;
    if (!live) t = 0;
    uint owb = t % wblocks; t /= wblocks;
    uint oy = t % hblocks * OUT_ROWS; t /= hblocks;
    uint cb = t % cblocks; t /= cblocks;
    uint g = t % p.groups;
    uint b = t / p.groups;
    uint ox0 = owb * px;
    int iy0 = int(oy * stride) - int(p.padding);
    int ix0 = int(ox0 * stride) - int(p.padding);
    // The first input column a window reads (ix0 − PARITY is even with UPSAMPLE 2:
    // tiles start at even columns).
    int x0 = up == 2 ? (ix0 - int(parity)) / 2 : ix0;
    uint taps = kh * kw;

    // A lane's weights of input channel ci start at wbase##J (advanced by wci per ci).
#ifdef TRANSPOSED
#define WBASE(OC) (g * p.cin_g * p.cout_g + OC) * taps
    uint wci = p.cout_g * taps;
#else
#define WBASE(OC) (g * p.cout_g + OC) * p.cin_g * taps
    uint wci = taps;
#endif
#define CHANNEL(J, U, V, W) \
    uint oc##J = cb * LANES * cpl + J * LANES + lane; \
    bool in##J = live && oc##J < p.cout_g; \
    uint wbase##J = WBASE(min(oc##J, p.cout_g - 1)); \
    float acc##J[OUT_ROWS * PX]; \
    float wk##J[K_MAX * K_MAX];
    FOR_J(CHANNEL, 0, 0, 0)
    REP_PX(ZERO_Q, 0, 0)
    REP_PX(ZERO_Q, PX, 0)

    for (uint ci = 0; ci < p.cin_g; ++ci) {
        uint xplane = (b * p.c_in + g * p.cin_g + ci) * p.h;
        REP_K(LOADW_KY, 0)
#define NEXT_CI(J, U, V, W) wbase##J += wci;
        FOR_J(NEXT_CI, 0, 0, 0)
        WINDOW_T xr[IN_ROWS_MAX * XR_MAX];
        IN_ROW(0) IN_ROW(1) IN_ROW(2) IN_ROW(3) IN_ROW(4)
        REP_PX(PIXEL, 0, 0)
        REP_PX(PIXEL, 1, 0)
    }

#ifdef HAS_BIAS
#define ADD(J, U, V, W) float add##J = bias[g * p.cout_g + min(oc##J, p.cout_g - 1)];
#else
#define ADD(J, U, V, W) float add##J = 0.0;
#endif
    FOR_J(ADD, 0, 0, 0)
#define YROW(J, U, V, W) uint yrow##J = ((b * p.c_out + g * p.cout_g + oc##J) * p.ho + oy) * p.wo;
    FOR_J(YROW, 0, 0, 0)
    REP_PX(PUT_Q0, 0, 0)
    REP_PX(PUT_Q1, PX, 0)
}
