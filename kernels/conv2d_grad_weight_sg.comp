#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d backward to the weight with output channels on subgroup lanes (the layout of
// conv2d_sg.comp): dweight[o, ci, ky, kx] = Σ_{b, oy, ox} dy[b, o, oy, ox] ·
// x[b, g·cin_g + ci, oy·stride − padding + ky·dilation, ox·stride − padding + kx·dilation].
// A group's weights of one output channel are rows t = ci·kh + ky of kw taps. A cluster
// of LANES invocations computes LANES·CPL output channels (lane l: l, l + LANES, …) ×
// ROWS consecutive rows t × all kw taps, over one chunk of the output tiles (b, oy, ox):
// per tile of PX output pixels each lane holds its channels' dy values, and for each
// row t the cluster loads the input window once (lane l its elements l, l + LANES, …);
// every lane takes each value from its owner with subgroupShuffle. Chunk c writes its
// sums to partial[c] (shape [chunks, C_out, cin_g·kh·kw]; with one chunk, the weight
// gradient itself), which sum_chunks.comp then adds in order: deterministic.
// Subgroup rules as in conv2d_sg.comp: clusters never diverge, every invocation runs
// to the end (those past the last block compute block 0 and store nothing).
// Every index into the accumulators and dy values is a constant (the loops over rows,
// taps and pixels are unrolled by macros, guarded by specialization constants).
//! variant p8c1: PX=8 CPL=1
//! variant p8c2: PX=8 CPL=2
//! variant p8c4: PX=8 CPL=4
//! variant p32c1: PX=32 CPL=1
//! variant p32c2: PX=32 CPL=2
//! variant p32c4: PX=32 CPL=4
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#include "conv2d.glsl"
#define LANES 8
// Window slices per lane (XR_MAX · LANES ≥ (PX − 1)·stride + (kw − 1)·dilation + 1),
// the widest kernel and the most rows a block takes (the host checks all three).
#define XR_MAX 9
#define KW_MAX 7
#define ROWS_MAX 8
layout(constant_id = 0) const uint KW = 3;
layout(constant_id = 1) const uint STRIDE = 1;
layout(constant_id = 2) const uint DILATION = 1;
// LANES where the device's subgroup size is LANES, 0 otherwise (as in conv2d_sg.comp).
layout(constant_id = 3) const uint SUBGROUP_IS_CLUSTER = 0;
layout(constant_id = 4) const uint ROWS = 1;
// 1 where dy's rows are whole quads (wo % 4 == 0, the host checks): dy is then read four
// pixels a fetch (DY4, the same tensor as DY), a quarter of the gathers.
layout(constant_id = 5) const uint DY_QUADS = 0;
layout(local_size_x = CONV_WG) in;

// Texel buffers: on lavapipe a scattered storage-buffer load runs lane by lane.
layout(set = 0, binding = 0) uniform textureBuffer X;
layout(set = 0, binding = 1) uniform textureBuffer DY;
layout(set = 0, binding = 2) writeonly buffer Partial { float partial[]; };
layout(set = 0, binding = 3) uniform textureBuffer DY4;

#define REP8(M, A, B, Q0) M(A, B, Q0) M(A, B, Q0 + 1) M(A, B, Q0 + 2) M(A, B, Q0 + 3) M(A, B, Q0 + 4) M(A, B, Q0 + 5) M(A, B, Q0 + 6) M(A, B, Q0 + 7)
#if PX == 8
#define REP_PX(M, A, B) REP8(M, A, B, 0)
#elif PX == 32
#define REP_PX(M, A, B) REP8(M, A, B, 0) REP8(M, A, B, 8) REP8(M, A, B, 16) REP8(M, A, B, 24)
#else
#error "PX is 8 or 32"
#endif
#define REP_KX(M, A) M(A, 0) M(A, 1) M(A, 2) M(A, 3) M(A, 4) M(A, 5) M(A, 6)
#define REP_ROWS(M) M(0) M(1) M(2) M(3) M(4) M(5) M(6) M(7)

#if CPL == 1
#define FOR_J(M, A, B, C) M(0, A, B, C)
#elif CPL == 2
#define FOR_J(M, A, B, C) M(0, A, B, C) M(1, A, B, C)
#else
#define FOR_J(M, A, B, C) M(0, A, B, C) M(1, A, B, C) M(2, A, B, C) M(3, A, B, C)
#endif

// dy of the lane's channel J at pixel ox0 + Q of the tile (zero past the row's end).
#define LOAD_DY1(J, Q, U, V) dv##J[Q] = mix(0.0, texelFetch(DY, int(dyrow##J + min(ox0 + (Q), p.wo - 1))).x, ox0 + (Q) < p.wo);
#define LOAD_DY(A, B, Q) FOR_J(LOAD_DY1, Q, 0, 0)
// The same from quads: pixels ox0 + 4K .. ox0 + 4K + 3 (a quad is inside the row or past it).
#define LOAD_DYQ1(J, K, U, V) { vec4 d = texelFetch(DY4, int((dyrow##J + min(ox0 + 4 * (K), p.wo - 4)) / 4)); \
        d = ox0 + 4 * (K) < p.wo ? d : vec4(0.0); \
        dv##J[4 * (K)] = d.x; dv##J[4 * (K) + 1] = d.y; dv##J[4 * (K) + 2] = d.z; dv##J[4 * (K) + 3] = d.w; }
#define LOAD_DYQ(A, B, Q) if ((Q) % 4 == 0) { FOR_J(LOAD_DYQ1, (Q) / 4, 0, 0) }
// One pixel Q of tap KX of row R: the input value from its owner lane, into every
// channel's accumulator.
#define FMA1(J, R, KX, Q) acc##J[(R) * KW_MAX + (KX)] += dv##J[Q] * xv;
#define STEP(R, KX, Q) { uint e = (Q) * stride + (KX) * dilation; float xv = subgroupShuffle(xr[e / LANES], first + e % LANES); FOR_J(FMA1, R, KX, Q) }
#define TAP(R, KX) if (KX < kw) { REP_PX(STEP, R, KX) }
// Inputs outside the image read a clamped position and select zero, without branches.
#define SLICE(S) if (S < slices) { \
        int ix = ix0 + int(S * LANES + lane); \
        float v = texelFetch(X, int(xrow + min(uint(max(ix, 0)), p.w - 1))).x; \
        xr[S] = mix(0.0, v, row_in && ix >= 0 && ix < int(p.w)); }
// Row R's input channel (within the batch item) and kernel row offset, computed once:
// divisions by a push constant are slow on lavapipe.
#define PREP_ROW(R) uint plane##R = 0; int dy##R = 0; if (R < rows) { \
        uint tr = min(t0 + R, kt - 1); \
        plane##R = g * p.cin_g + tr / p.kh; \
        dy##R = int(tr % p.kh * dilation) - int(p.padding); }
#define ROW(R) if (R < rows) { \
        int iy = int(oy * stride) + dy##R; \
        bool row_in = iy >= 0 && iy < int(p.h); \
        uint xrow = ((b * p.c_in + plane##R) * p.h + min(uint(max(iy, 0)), p.h - 1)) * p.w; \
        float xr[XR_MAX]; \
        SLICE(0) SLICE(1) SLICE(2) SLICE(3) SLICE(4) SLICE(5) SLICE(6) SLICE(7) SLICE(8) \
        REP_KX(TAP, R) }

#define ZERO_KX(R, KX) FOR_J(ZERO1, R, KX, 0)
#define ZERO1(J, R, KX, U) acc##J[(R) * KW_MAX + (KX)] = 0.0;
#define ZERO_ROW(R) REP_KX(ZERO_KX, R)
#define PUT1(J, R, KX, U) if (in##J && KX < kw) partial[out##J + (t0 + R) * kw + KX] = acc##J[(R) * KW_MAX + (KX)];
#define PUT_KX(R, KX) FOR_J(PUT1, R, KX, 0)
#define PUT_ROW(R) if (R < rows && t0 + R < kt) { REP_KX(PUT_KX, R) }

void main() {
    // Copies of the specialization constants (expressions of them would become
    // OpSpecConstantOp, which the reflection cannot read).
    uint kw = KW, stride = STRIDE, dilation = DILATION, whole = SUBGROUP_IS_CLUSTER, rows = ROWS, chunks = p.chunks, dy_quads = DY_QUADS;
    uint px = PX;
    uint window = (px - 1) * stride + (kw - 1) * dilation + 1;
    uint slices = div_up(window, LANES);

    uint lane = gl_SubgroupInvocationID % LANES;
    uint first = whole == LANES ? 0 : gl_SubgroupInvocationID - lane;   // the cluster's first lane
    uint cluster = gl_SubgroupID * (gl_SubgroupSize / LANES) + gl_SubgroupInvocationID / LANES;
    uint t = workgroup_index() * (CONV_WG / LANES) + cluster;
    uint kt = p.cin_g * p.kh;                     // rows (ci, ky) of one output channel
    uint tblocks = div_up(kt, rows);
    uint cblocks = div_up(p.cout_g, LANES * CPL);
    bool live = t < chunks * p.groups * cblocks * tblocks;
    if (!live) t = 0;
    uint tb = t % tblocks; t /= tblocks;
    uint cb = t % cblocks; t /= cblocks;
    uint g = t % p.groups;
    uint chunk = t / p.groups;
    uint t0 = tb * rows;
    // The chunk's tiles: [q0, q1) of the N·ho·wblocks tiles of PX output pixels, in
    // order of (b, oy, owb), so that a chunk may end inside a row.
    uint wblocks = div_up(p.wo, px);
    uint ntiles = p.n * p.ho * wblocks;
    uint q0 = chunk * ntiles / chunks, q1 = (chunk + 1) * ntiles / chunks;

#define CHANNEL(J, U, V, W) \
    uint oc##J = cb * LANES * CPL + J * LANES + lane; \
    bool in##J = live && oc##J < p.cout_g; \
    uint dyc##J = g * p.cout_g + min(oc##J, p.cout_g - 1); \
    uint out##J = (chunk * p.c_out + dyc##J) * kt * kw; \
    float acc##J[ROWS_MAX * KW_MAX]; \
    float dv##J[PX]; \
    uint dyrow##J = 0;
    FOR_J(CHANNEL, 0, 0, 0)
    REP_ROWS(ZERO_ROW)
    REP_ROWS(PREP_ROW)

    // Tile (b, oy, owb) advanced without divisions.
    uint row = q0 / wblocks, owb = q0 % wblocks;
    uint b = row / p.ho, oy = row % p.ho;
#define DYROW(J, U, V, W) dyrow##J = ((b * p.c_out + dyc##J) * p.ho + oy) * p.wo;
    FOR_J(DYROW, 0, 0, 0)
    for (uint q = q0; q < q1; ++q) {
        uint ox0 = owb * px;
        int ix0 = int(ox0 * stride) - int(p.padding);
        if (dy_quads == 1) {
            REP_PX(LOAD_DYQ, 0, 0)
        } else {
            REP_PX(LOAD_DY, 0, 0)
        }
        REP_ROWS(ROW)
        if (++owb == wblocks) {
            owb = 0;
            if (++oy == p.ho) {
                oy = 0;
                ++b;
            }
            FOR_J(DYROW, 0, 0, 0)
        }
    }
    REP_ROWS(PUT_ROW)
}
