#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d forward to one output channel (C_out = 1, stride 1, no dilation or groups; a
// 1×1 kernel, or a 3×3 one padded by 1): y[b, 0, y, x] = bias + Σ_{ci, ky, kx}
// w[0, ci, ky, kx] · x[b, ci, y + ky − pad, x + kx − pad].
// Why its own kernel: the subgroup kernels put output channels on lanes, so with one
// channel 7 of 8 lanes idled and each input value was a gather of its own. Here every
// invocation computes four consecutive output pixels (a quad), reading the input four
// floats a fetch (R32G32B32A32 texel view); the weights are the same on every lane.
// 1×1: quads of the flattened image (h·w % 4 == 0). 3×3: quads of a row (w % 4 == 0) and
// ROWS output rows, from ROWS + 2 input rows of three quads each (the quad and its two
// neighbours: six pixels of window); zero outside the image. src/ops/conv2d.rs checks.
//! variant bias: HAS_BIAS
//! variant nobias: NO_BIAS
#include "conv2d.glsl"
layout(constant_id = 0) const uint K = 3;
layout(constant_id = 1) const uint ROWS = 1;
#define ROWS_MAX 4
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) uniform textureBuffer X4;
// The weights as a uniform buffer: lavapipe reads a storage buffer one lane at a time
// (a loop over the lanes, each value bounds-checked), a uniform buffer with one gather.
// 1024 quads, the 16 KiB every device allows (src/ops/conv2d.rs: TO_ONE_WEIGHTS_MAX).
layout(set = 0, binding = 1) uniform W { vec4 w4[1024]; };
#define WT(I) w4[(I) >> 2][(I) & 3]
layout(set = 0, binding = 2) writeonly buffer Y { vec4 y4[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 3) readonly buffer B { float bias[]; };
#define ADD bias[0]
#else
#define ADD 0.0
#endif

// Input row R of the block (image row oy0 − 1 + R), its window as the three vectors a
// kernel column takes (pixels x−1.., x.., x+1..), into every output row it reaches.
// (The index is clamped only so that the rows the guard drops still compile.)
#define TAPS(R, KY) if ((R) - (KY) >= 0 && (R) - (KY) < int(rows)) \
        acc[clamp((R) - (KY), 0, ROWS_MAX - 1)] += wv[3 * (KY)] * left + wv[3 * (KY) + 1] * mid + wv[3 * (KY) + 2] * right;
#define IN_ROW(R) if ((R) < int(rows) + 2) { \
        int iy = int(oy0) - 1 + (R); \
        bool row_in = iy >= 0 && iy < int(p.h); \
        uint rowq = plane + uint(clamp(iy, 0, int(p.h) - 1)) * wq; \
        vec4 m = texelFetch(X4, int(rowq + qx)); \
        float l = texelFetch(X4, int(rowq + max(qx, 1u) - 1)).w; \
        float r = texelFetch(X4, int(rowq + min(qx + 1, wq - 1))).x; \
        m = row_in ? m : vec4(0.0); \
        l = row_in && qx > 0 ? l : 0.0; \
        r = row_in && qx + 1 < wq ? r : 0.0; \
        vec4 left = vec4(l, m.xyz), mid = m, right = vec4(m.yzw, r); \
        TAPS(R, 0) TAPS(R, 1) TAPS(R, 2) }

void main() {
    uint k = K, rows = ROWS;
    uint t = workgroup_index() * CONV_WG + gl_LocalInvocationIndex;
    if (k == 1) {
        uint quads = p.h * p.w / 4;
        if (t >= p.n * quads) return;
        uint b = t / quads, q = t % quads;
        uint xq = b * p.c_in * quads + q;
        vec4 acc = vec4(0.0);
        for (uint ci = 0; ci < p.c_in; ++ci, xq += quads) {
            acc += WT(ci) * texelFetch(X4, int(xq));
        }
        y4[b * quads + q] = acc + ADD;
        return;
    }
    uint wq = p.w / 4;
    uint rblocks = div_up(p.h, rows);
    if (t >= p.n * rblocks * wq) return;
    uint qx = t % wq;
    t /= wq;
    uint oy0 = t % rblocks * rows;
    uint b = t / rblocks;
    vec4 acc[ROWS_MAX];
    for (uint j = 0; j < ROWS_MAX; ++j) acc[j] = vec4(0.0);
    uint plane_quads = p.h * wq;
    for (uint ci = 0; ci < p.c_in; ++ci) {
        float wv[9];
        for (uint i = 0; i < 9; ++i) wv[i] = WT(ci * 9 + i);
        uint plane = (b * p.c_in + ci) * plane_quads;
        IN_ROW(0) IN_ROW(1) IN_ROW(2) IN_ROW(3) IN_ROW(4) IN_ROW(5)
    }
    for (uint j = 0; j < ROWS_MAX; ++j) {
        if (j < rows && oy0 + j < p.h) y4[(b * p.h + oy0 + j) * wq + qx] = acc[j] + ADD;
    }
}
