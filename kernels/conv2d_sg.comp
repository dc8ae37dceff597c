#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d forward (as conv2d.comp) with output channels on subgroup lanes. The subgroup
// is split into clusters of LANES invocations with consecutive subgroup invocation ids;
// a cluster computes LANES·CPL output channels of one group (lane l: channels
// l, l + LANES, …) × PX consecutive pixels of one output row. For each input channel and
// kernel row the cluster loads the input window the PX pixels read (lane l its elements
// l, l + LANES, …) once, and every lane takes each value from its owner with
// subgroupShuffle. Correct for any subgroup size that is a multiple of LANES and divides
// the workgroup size (the host checks; src/ops/conv2d.rs); clusters never diverge (all
// of a cluster's lanes share the pixel tile, so every branch is uniform in a cluster),
// and every invocation runs to the end (those past the last tile compute tile 0 and
// store nothing), so the lanes that a shuffle reads are active.
// The tile (PX, CPL) is a define of each variant and the loops over kernel columns,
// pixels and channels are unrolled here by macros (lavapipe does not unroll them
// otherwise); the kernel's shape, stride and dilation are specialization constants, so
// that the unrolled code's indices are constants.
//! variant p8c2_bias: HAS_BIAS PX=8 CPL=2
//! variant p8c2_nobias: PX=8 CPL=2
//! variant p8c4_bias: HAS_BIAS PX=8 CPL=4
//! variant p8c4_nobias: PX=8 CPL=4
//! variant p32c1_bias: HAS_BIAS PX=32 CPL=1
//! variant p32c1_nobias: PX=32 CPL=1
//! variant p32c2_bias: HAS_BIAS PX=32 CPL=2
//! variant p32c2_nobias: PX=32 CPL=2
//! variant p32c4_bias: HAS_BIAS PX=32 CPL=4
//! variant p32c4_nobias: PX=32 CPL=4
//! variant t8c2: TRANSPOSED PX=8 CPL=2
//! variant t8c4: TRANSPOSED PX=8 CPL=4
//! variant t32c1: TRANSPOSED PX=32 CPL=1
//! variant t32c2: TRANSPOSED PX=32 CPL=2
//! variant t32c4: TRANSPOSED PX=32 CPL=4
// TRANSPOSED: the grad-input of a conv as this forward (src/ops/conv2d.rs): x is dy
// (upsampled by the conv's stride, UPSAMPLE), y is dx, the push constants describe the
// transposed conv (channels swapped, stride 1, padding dilation·(k − 1) − padding) and
// the weight is the forward's, read as w'[c, o, ky, kx] = w[o, c, kh − 1 − ky, kw − 1 − kx].
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#include "conv2d.glsl"
#define LANES 8
// LANES-element slices of the input window that a lane holds (XR_MAX · LANES ≥
// (PX − 1)·stride + (kw − 1)·dilation + 1) and the widest kernel (the host checks both).
#define XR_MAX 9
#define KW_MAX 7
#define KH_MAX 7
layout(constant_id = 0) const uint KH = 3;
layout(constant_id = 1) const uint KW = 3;
layout(constant_id = 2) const uint STRIDE = 1;
layout(constant_id = 3) const uint DILATION = 1;
// LANES where the device's subgroup size is LANES (the host passes 0 otherwise): the
// clusters are then the subgroups and the shuffles read constant lanes.
layout(constant_id = 4) const uint SUBGROUP_IS_CLUSTER = 0;
layout(constant_id = 5) const uint UPSAMPLE = 1;
// With UPSAMPLE 2: the parity of the (transposed) padding. Tiles start at even columns,
// so the window element e is an upsampled zero unless e % 2 == PARITY: those steps are
// left out at compile time, and only the kernel rows that meet an input row run.
layout(constant_id = 6) const uint PARITY = 0;
layout(local_size_x = CONV_WG) in;

// Inputs and weights are read through texel buffers: on lavapipe a scattered
// storage-buffer load runs lane by lane, a texel fetch is one gather.
layout(set = 0, binding = 0) uniform textureBuffer X;
layout(set = 0, binding = 1) uniform textureBuffer Wt;
#define x(I) texelFetch(X, int(I)).x
#define weight(I) texelFetch(Wt, int(I)).x
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 3) readonly buffer B { float bias[]; };
#endif

#ifdef TRANSPOSED
#define LW(J, KX, U) wv##J[KX] = weight(w##J + wtap - KX);
#else
#define LW(J, KX, U) wv##J[KX] = weight(w##J + wtap + KX);
#endif
#if CPL == 1
#define FOR_J(M, A, B) M(0, A, B)
#elif CPL == 2
#define FOR_J(M, A, B) M(0, A, B) M(1, A, B)
#else
#define FOR_J(M, A, B) M(0, A, B) M(1, A, B) M(2, A, B) M(3, A, B)
#endif
#define LOAD_W(KX) if (KX < kw) { FOR_J(LW, KX, 0) }
// Tap KX of output pixel Q is live: inside the kernel, and with UPSAMPLE 2 on a column
// that is not a zero (known at compile time).
#define LIVE(KX, Q) (KX < kw && (up != 2 || ((Q) * stride + (KX) * dilation) % 2 == parity))
#define MAC(J, Q, KX) acc##J[Q] += wv##J[KX] * xv;
#define TAP(KX, Q) if (LIVE(KX, Q)) { uint e = (Q) * stride + (KX) * dilation; \
        float xv = subgroupShuffle(xr[e / LANES], first + e % LANES); FOR_J(MAC, Q, KX) }
// A kernel row's taps of one output pixel before the next pixel: llvmpipe keeps the
// accumulators in memory, so each is loaded and stored once for its up to KW_MAX
// multiply-adds, and the channels' sums are independent chains (order kx as before:
// the same sums).
#define PIXEL(U, Q) { TAP(0, Q) TAP(1, Q) TAP(2, Q) TAP(3, Q) TAP(4, Q) TAP(5, Q) TAP(6, Q) }
// Every index into the accumulators is a constant (no loops over them), so that they
// stay in registers.
#define REP8(M, A, Q0) M(A, Q0) M(A, Q0 + 1) M(A, Q0 + 2) M(A, Q0 + 3) M(A, Q0 + 4) M(A, Q0 + 5) M(A, Q0 + 6) M(A, Q0 + 7)
#if PX == 8
#define REP(M, A) REP8(M, A, 0)
#elif PX != 32
#error "PX is 8 or 32"
#else
#define REP(M, A) REP8(M, A, 0) REP8(M, A, 8) REP8(M, A, 16) REP8(M, A, 24)
#endif
#define ZERO(ACC, Q) ACC[Q] = 0.0;
#define PUT(ACC, Q) if (ox0 + (Q) < p.wo) y[yrow + ox0 + (Q)] = ACC[Q] + add;
#ifdef TRANSPOSED
#define WTAP(KY) ci * wci + (kh - 1 - (KY)) * kw + kw - 1
#else
#define WTAP(KY) ci * wci + (KY) * kw
#endif
// Inputs outside the image read a clamped position and select zero, without branches.
// The input is x upsampled by UPSAMPLE (the transposed conv of a strided conv): virtual
// position v holds x[v / UPSAMPLE] where UPSAMPLE divides v, zero elsewhere.
#define SLICE(R) if (R < slices) { \
        int ix = ix0 + int(R * LANES + lane); \
        uint vx = uint(max(ix, 0)); \
        float v = x(xrow + min(vx / up, p.w - 1)); \
        xr[R] = mix(0.0, v, row_in && ix >= 0 && vx % up == 0 && vx / up < p.w); }
#define ROW(KY) { \
        int iy = iy0 + int(KY * dilation); \
        uint vy = uint(max(iy, 0)); \
        bool row_in = iy >= 0 && vy % up == 0 && vy / up < p.h; \
        uint xrow = (xplane + min(vy / up, p.h - 1)) * p.w; \
        float xr[XR_MAX]; \
        SLICE(0) SLICE(1) SLICE(2) SLICE(3) SLICE(4) SLICE(5) SLICE(6) SLICE(7) SLICE(8) \
        uint wtap = WTAP(KY); \
        LOAD_W(0) LOAD_W(1) LOAD_W(2) LOAD_W(3) LOAD_W(4) LOAD_W(5) LOAD_W(6) \
        REP(PIXEL, 0) }

void main() {
    // Copies of the specialization constants (expressions of them would become
    // OpSpecConstantOp, which the reflection cannot read).
    uint kh = KH, kw = KW, stride = STRIDE, dilation = DILATION, whole = SUBGROUP_IS_CLUSTER;
    uint px = PX, cpl = CPL, up = UPSAMPLE, parity = PARITY;
    uint window = (px - 1) * stride + (kw - 1) * dilation + 1;
    uint slices = div_up(window, LANES);

    uint lane = gl_SubgroupInvocationID % LANES;
    uint first = whole == LANES ? 0 : gl_SubgroupInvocationID - lane;   // the cluster's first lane
    uint cluster = gl_SubgroupID * (gl_SubgroupSize / LANES) + gl_SubgroupInvocationID / LANES;
    uint t = workgroup_index() * (CONV_WG / LANES) + cluster;
    uint wblocks = div_up(p.wo, px);
    uint cblocks = div_up(p.cout_g, LANES * cpl);
    bool live = t < p.n * p.groups * cblocks * p.ho * wblocks;
    if (!live) t = 0;
    uint owb = t % wblocks; t /= wblocks;
    uint oy = t % p.ho; t /= p.ho;
    uint cb = t % cblocks; t /= cblocks;
    uint g = t % p.groups;
    uint b = t / p.groups;

    uint ox0 = owb * px;
    uint taps = kh * kw;
    int iy0 = int(oy * stride) - int(p.padding);
    int ix0 = int(ox0 * stride) - int(p.padding);
    // Per channel of the lane: whether it is one of the group's, its weights' offset
    // (channels past the group's read the last one's and store nothing), accumulators.
#ifdef TRANSPOSED
    // The forward's weight [g·cin_g + ci, oc, ·, ·] with this kernel's cin_g, cout_g.
#define WBASE(OC) (g * p.cin_g * p.cout_g + OC) * taps
    uint wci = p.cout_g * taps;
#else
#define WBASE(OC) (g * p.cout_g + OC) * p.cin_g * taps
    uint wci = taps;
#endif
#define CHANNEL(J) \
    uint oc##J = cb * LANES * cpl + J * LANES + lane; \
    bool in##J = oc##J < p.cout_g; \
    uint w##J = WBASE(min(oc##J, p.cout_g - 1)); \
    float acc##J[PX]; \
    REP(ZERO, acc##J) \
    float wv##J[KW_MAX];
    CHANNEL(0)
#if CPL >= 2
    CHANNEL(1)
#endif
#if CPL == 4
    CHANNEL(2)
    CHANNEL(3)
#endif

    // Upsampled by 2 with an odd dilation, every other kernel row meets only zeros.
    bool halve = up == 2 && dilation % 2 == 1;
    uint ky_first = halve ? uint(iy0 & 1) : 0, ky_step = halve ? 2 : 1;
    for (uint ci = 0; ci < p.cin_g; ++ci) {
        uint xplane = (b * p.c_in + g * p.cin_g + ci) * p.h;
        for (uint ky = ky_first; ky < kh; ky += ky_step) ROW(ky)
    }

    if (!live) return;
#ifdef HAS_BIAS
#define ADD(W, OC) (bias[g * p.cout_g + OC])
#else
#define ADD(W, OC) 0.0
#endif
#define STORE(IN, OC, ACC) if (IN) { \
        float add = ADD(W, OC); \
        uint yrow = ((b * p.c_out + g * p.cout_g + OC) * p.ho + oy) * p.wo; \
        REP(PUT, ACC) }
    STORE(in0, oc0, acc0)
#if CPL >= 2
    STORE(in1, oc1, acc1)
#endif
#if CPL == 4
    STORE(in2, oc2, acc2)
    STORE(in3, oc3, acc3)
#endif
}
