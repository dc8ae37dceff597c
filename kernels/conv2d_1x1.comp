#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d forward of a 1×1 kernel (stride 1, no padding): per group a matrix product
// over the flattened pixels. Output channels on subgroup lanes as in conv2d_sg.comp,
// but inputs and weights are read four floats at a time (R32G32B32A32 texel views): on
// lavapipe a texel fetch costs about 30 multiply-adds whatever its width, and a 1×1
// conv does only 16 multiply-adds per scalar fetch in the two-row kernel; here a
// cluster's tile is 32 pixels × 32 channels and one input channel's 32 pixels are one
// fetch a lane (lane l holds pixels 4l..4l+3, broadcast by subgroupShuffle).
// A lane owns four consecutive channels, so the TRANSPOSED weight w'[c, o] = w[o, c]
// (the grad input) is also read as a quad along c. Needs C_in/groups, C_out/groups and
// h·w multiples of 4 (src/ops/conv2d.rs checks).
// STRIDE 2, forward: output pixel (y, x) reads input pixel (2y, 2x), a lane's quad the
// even floats of two input quads (no subsample pass: each is read once, and only here).
// Needs wo % 4 == 0 (a quad in one row) and an even w (quads aligned). Transposed (the
// grad input of a stride-2 1×1): the tiles run over dy's pixels (h × w here, w % 4 == 0)
// and each lane's quad goes to dx (ho × wo = 2h × 2w, or one row less) at even rows and
// columns, with the zeros between: dx whole, no scatter pass.
//! variant bias: HAS_BIAS
//! variant nobias: NO_BIAS
//! variant t: TRANSPOSED
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#include "conv2d.glsl"
#define LANES 8
#define CPL 4
#define PX 32
layout(constant_id = 0) const uint SUBGROUP_IS_CLUSTER = 0;
layout(constant_id = 1) const uint STRIDE = 1;
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) uniform textureBuffer X4;
layout(set = 0, binding = 1) uniform textureBuffer W4;
layout(set = 0, binding = 2) writeonly buffer Y { vec4 y4[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 3) readonly buffer B { float bias[]; };
#endif

#define FOR_J(M, A) M(0, A) M(1, A) M(2, A) M(3, A)
#define REP8(M, A, Q0) M(A, Q0) M(A, Q0 + 1) M(A, Q0 + 2) M(A, Q0 + 3) M(A, Q0 + 4) M(A, Q0 + 5) M(A, Q0 + 6) M(A, Q0 + 7)
#define REP_PX(M, A) REP8(M, A, 0) REP8(M, A, 8) REP8(M, A, 16) REP8(M, A, 24)

// wq##I: the lane's weights of one quad of reduction channels: forward, wq##J holds
// channel J's weights of the quad's 4 input channels; transposed, wq##S holds input
// channel S's weights of the lane's 4 channels.
#ifdef TRANSPOSED
#define WEIGHT(J, S) wq##S[J]
#else
#define WEIGHT(J, S) wq##J[S]
#endif
// Pixel Q of the 4 input channels, then each channel's accumulator takes its 4
// multiply-adds in a row (llvmpipe keeps accumulators in memory: one load and one
// store per 4 multiply-adds, not per one).
#define FMA4(J, Q) acc##J[Q] += WEIGHT(J, 0) * xv0 + WEIGHT(J, 1) * xv1 + WEIGHT(J, 2) * xv2 + WEIGHT(J, 3) * xv3;
#define BCAST(S, Q) float xv##S = subgroupShuffle(xq##S[(Q) % 4], first + (Q) / 4);
#define STEP(U, Q) { BCAST(0, Q) BCAST(1, Q) BCAST(2, Q) BCAST(3, Q) FOR_J(FMA4, Q) }
#define INPUT(S, U) vec4 xq##S = texelFetch(X4, int(xquad + (S) * plane_quads)); \
        if (gather) { vec4 next = texelFetch(X4, int(xquad + (S) * plane_quads + 1)); xq##S = vec4(xq##S.xz, next.xz); } \
        xq##S = pix_in ? xq##S : vec4(0.0);

void main() {
    uint whole = SUBGROUP_IS_CLUSTER;
    uint lane = gl_SubgroupInvocationID % LANES;
    uint first = whole == LANES ? 0 : gl_SubgroupInvocationID - lane;
    uint cluster = gl_SubgroupID * (gl_SubgroupSize / LANES) + gl_SubgroupInvocationID / LANES;
    uint t = workgroup_index() * (CONV_WG / LANES) + cluster;
    uint stride = STRIDE;
#ifdef TRANSPOSED
    bool gather = false, scatter = stride == 2;
#else
    bool gather = stride == 2, scatter = false;
#endif
    // Pixels a plane the tiles run over: the output's, or dy's where they scatter.
    uint hw = scatter ? p.h * p.w : p.ho * p.wo;
    uint out_plane = p.ho * p.wo;
    uint plane_quads = p.h * p.w / 4;
    uint pblocks = div_up(hw, PX);
    uint cblocks = div_up(p.cout_g, LANES * CPL);
    bool live = t < p.n * p.groups * cblocks * pblocks;
    if (!live) t = 0;
    uint pb = t % pblocks; t /= pblocks;
    uint cb = t % cblocks; t /= cblocks;
    uint g = t % p.groups;
    uint b = t / p.groups;
    uint p0 = pb * PX;
    // The lane's channels oc0..oc0+3 (all in the group or none: cout_g % 4 == 0).
    uint oc0 = cb * LANES * CPL + CPL * lane;
    bool ch_in = live && oc0 < p.cout_g;
    uint oc = min(oc0, p.cout_g - CPL);
    bool pix_in = p0 + 4 * lane < hw;
    // Quad index of the lane's 4 pixels of the first reduction channel.
    uint out_quad = min(p0 / 4 + lane, hw / 4 - 1);  // (of the pixels the tiles run over)
    uint in_quad = out_quad;
    if (gather) {
        uint oy = 4 * out_quad / p.wo, ox = 4 * out_quad % p.wo;
        in_quad = (2 * oy * p.w + 2 * ox) / 4;
    }
    uint xquad = (b * p.c_in + g * p.cin_g) * plane_quads + in_quad;
#ifdef TRANSPOSED
    // w'[c, o] = w[o, c] with w [C_in' (= this conv's C_in), C_out'/groups]: the quad
    // of the lane's channels of input channel ci.
    uint wquad = ((g * p.cin_g) * p.cout_g + oc) / 4;
    uint wstep = p.cout_g / 4;
#else
    uint wquad = ((g * p.cout_g + oc) * p.cin_g) / 4;
    uint wstep = p.cin_g / 4;
#endif
#define ACC(J, U) float acc##J[PX];
    FOR_J(ACC, 0)
#define ZERO1(J, Q) acc##J[Q] = 0.0;
#define ZERO_Q(U, Q) FOR_J(ZERO1, Q)
    REP_PX(ZERO_Q, 0)

    for (uint q = 0; q < p.cin_g / 4; ++q) {
        // Forward: channel I's weights of input channels 4q..4q+3 (rows of cin_g/4
        // quads); transposed: input channel 4q+I's weights of the lane's channels.
#define LOADW(I, U) vec4 wq##I = texelFetch(W4, int(wquad + I * wstep));
        FOR_J(LOADW, 0)
        FOR_J(INPUT, 0)
        REP_PX(STEP, 0)
        xquad += 4 * plane_quads;
#ifdef TRANSPOSED
        wquad += 4 * wstep;
#else
        wquad += 1;
#endif
    }

    if (!ch_in) return;
#define STORE_J(J, U) { \
        uint plane = (b * p.c_out + g * p.cout_g + oc + J) * out_plane; \
        uint yquad = (plane + p0) / 4; \
        float add = ADD(J); \
        STORE_QUADS(J) }
#ifdef HAS_BIAS
#define ADD(J) bias[g * p.cout_g + oc + J]
#else
#define ADD(J) 0.0
#endif
    // Pixels p0..p0+31: eight quads, those inside the plane (hw % 4 == 0).
#define QUAD(J, K) if (p0 + 4 * K < hw) { \
        vec4 v = vec4(acc##J[4 * K], acc##J[4 * K + 1], acc##J[4 * K + 2], acc##J[4 * K + 3]) + add; \
        if (scatter) SCATTER(v, p0 + 4 * K) else y4[yquad + K] = v; }
// dy pixels PIX..PIX+3 (one row) to dx row 2·sy, columns 2·sx.., and the row below zero.
#define SCATTER(V, PIX) { \
        uint sy = (PIX) / p.w, sx = (PIX) % p.w; \
        uint dq = (plane + 2 * sy * p.wo + 2 * sx) / 4; \
        y4[dq] = vec4(V.x, 0.0, V.y, 0.0); \
        y4[dq + 1] = vec4(V.z, 0.0, V.w, 0.0); \
        if (2 * sy + 1 < p.ho) { y4[dq + p.wo / 4] = vec4(0.0); y4[dq + p.wo / 4 + 1] = vec4(0.0); } }
#define STORE_QUADS(J) QUAD(J, 0) QUAD(J, 1) QUAD(J, 2) QUAD(J, 3) QUAD(J, 4) QUAD(J, 5) QUAD(J, 6) QUAD(J, 7)
    FOR_J(STORE_J, 0)
}
