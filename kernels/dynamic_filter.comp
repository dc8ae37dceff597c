#version 450
// Dynamic 1x1 filter: y[n,i,p] = sum_j W[n,i,j] * in[n,j,p] with in = [f; x], i.e.
// j < D reads f[n,j,p] and j >= D reads x[n,j-D,p]; W is [N, D, D+4] row-major.
// One invocation computes ROWS consecutive output channels of PIX pixels (strided by
// WG_SIZE, so neighbouring invocations read neighbouring pixels): each input value is
// loaded once per ROWS products and each weight once per PIX. Grid: x = groups of
// WG_SIZE * PIX pixels, y = blocks of ROWS output channels, z = pairs n.
#include "common.glsl"
#define ROWS 8
#define PIX 4
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer F { float f[]; };
layout(set = 0, binding = 1) readonly buffer X { float x[]; };
layout(set = 0, binding = 2) readonly buffer Wt { float w[]; };
layout(set = 0, binding = 3) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint d; uint hw; } p;

void main() {
    uint pix0 = gl_WorkGroupID.x * (WG_SIZE * PIX) + gl_LocalInvocationID.x;
    uint i0 = gl_WorkGroupID.y * ROWS;
    uint n = gl_WorkGroupID.z;
    if (pix0 >= p.hw) return;
    uint k = p.d + 4;
    uint wbase = n * p.d * k;
    // Rows past D and pixels past H*W (in the last blocks) repeat the last one; their
    // results are not stored.
    uint row[ROWS];
    uint px[PIX];
    float acc[ROWS][PIX];
    for (uint r = 0; r < ROWS; ++r) row[r] = wbase + min(i0 + r, p.d - 1) * k;
    for (uint t = 0; t < PIX; ++t) px[t] = min(pix0 + t * WG_SIZE, p.hw - 1);
    for (uint r = 0; r < ROWS; ++r)
        for (uint t = 0; t < PIX; ++t) acc[r][t] = 0.0;
    uint fbase = n * p.d * p.hw;
    for (uint j = 0; j < p.d; ++j) {
        float v[PIX];
        for (uint t = 0; t < PIX; ++t) v[t] = f[fbase + j * p.hw + px[t]];
        for (uint r = 0; r < ROWS; ++r) {
            float wr = w[row[r] + j];
            for (uint t = 0; t < PIX; ++t) acc[r][t] += wr * v[t];
        }
    }
    uint xbase = n * 4 * p.hw;
    for (uint j = 0; j < 4; ++j) {
        float v[PIX];
        for (uint t = 0; t < PIX; ++t) v[t] = x[xbase + j * p.hw + px[t]];
        for (uint r = 0; r < ROWS; ++r) {
            float wr = w[row[r] + p.d + j];
            for (uint t = 0; t < PIX; ++t) acc[r][t] += wr * v[t];
        }
    }
    for (uint t = 0; t < PIX; ++t) {
        uint pix = pix0 + t * WG_SIZE;
        if (pix >= p.hw) break;
        for (uint r = 0; r < ROWS; ++r) {
            if (i0 + r < p.d) y[(n * p.d + i0 + r) * p.hw + pix] = acc[r][t];
        }
    }
}
