#version 450
// Dynamic 1x1 filter, gradient of the inputs: din[n,j,p] = sum_i W[n,i,j] * dy[n,i,p]
// for j < D + 4; j < D goes to df[n,j,p], j >= D to dx[n,j-D,p]. One invocation
// computes ROWS consecutive input channels j of PIX pixels (strided by WG_SIZE), as in
// dynamic_filter.comp. Grid: x = groups of WG_SIZE * PIX pixels, y = blocks of ROWS
// input channels, z = pairs n.
#include "common.glsl"
#define ROWS 8
#define PIX 4
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Wt { float w[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Df { float df[]; };
layout(set = 0, binding = 3) writeonly buffer Dx { float dx[]; };
layout(push_constant) uniform Push { uint d; uint hw; } p;

void main() {
    uint pix0 = gl_WorkGroupID.x * (WG_SIZE * PIX) + gl_LocalInvocationID.x;
    uint j0 = gl_WorkGroupID.y * ROWS;
    uint n = gl_WorkGroupID.z;
    if (pix0 >= p.hw) return;
    uint k = p.d + 4;
    uint wbase = n * p.d * k;
    // Columns past D+4 and pixels past H*W (in the last blocks) repeat the last one;
    // their results are not stored.
    uint col[ROWS];
    uint px[PIX];
    float acc[ROWS][PIX];
    for (uint r = 0; r < ROWS; ++r) col[r] = wbase + min(j0 + r, k - 1);
    for (uint t = 0; t < PIX; ++t) px[t] = min(pix0 + t * WG_SIZE, p.hw - 1);
    for (uint r = 0; r < ROWS; ++r)
        for (uint t = 0; t < PIX; ++t) acc[r][t] = 0.0;
    uint ybase = n * p.d * p.hw;
    for (uint i = 0; i < p.d; ++i) {
        float v[PIX];
        for (uint t = 0; t < PIX; ++t) v[t] = dy[ybase + i * p.hw + px[t]];
        for (uint r = 0; r < ROWS; ++r) {
            float wr = w[col[r] + i * k];
            for (uint t = 0; t < PIX; ++t) acc[r][t] += wr * v[t];
        }
    }
    for (uint t = 0; t < PIX; ++t) {
        uint pix = pix0 + t * WG_SIZE;
        if (pix >= p.hw) break;
        for (uint r = 0; r < ROWS; ++r) {
            uint j = j0 + r;
            if (j < p.d) df[(n * p.d + j) * p.hw + pix] = acc[r][t];
            else if (j < k) dx[(n * 4 + j - p.d) * p.hw + pix] = acc[r][t];
        }
    }
}
