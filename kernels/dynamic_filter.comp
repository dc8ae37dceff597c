#version 450
// Dynamic 1x1 filter: y[n,i,p] = sum_j W[n,i,j] * in[n,j,p] with in = [f; x], i.e.
// j < D reads f[n,j,p] and j >= D reads x[n,j-D,p]; W is [N, D, D+4] row-major.
// One invocation computes ROWS consecutive output channels of one pixel, so that each
// input value is loaded once per ROWS products. Grid: x = pixel groups, y = blocks of
// ROWS output channels, z = pairs n.
#include "common.glsl"
#define ROWS 8
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer F { float f[]; };
layout(set = 0, binding = 1) readonly buffer X { float x[]; };
layout(set = 0, binding = 2) readonly buffer Wt { float w[]; };
layout(set = 0, binding = 3) writeonly buffer Y { float y[]; };
layout(push_constant) uniform Push { uint d; uint hw; } p;

void main() {
    uint pix = gl_WorkGroupID.x * WG_SIZE + gl_LocalInvocationID.x;
    uint i0 = gl_WorkGroupID.y * ROWS;
    uint n = gl_WorkGroupID.z;
    if (pix >= p.hw) return;
    uint k = p.d + 4;
    uint wbase = n * p.d * k;
    // Rows past D (the last block) repeat row D-1; their results are not stored.
    uint row[ROWS];
    float acc[ROWS];
    for (uint r = 0; r < ROWS; ++r) {
        row[r] = wbase + min(i0 + r, p.d - 1) * k;
        acc[r] = 0.0;
    }
    uint fbase = n * p.d * p.hw + pix;
    for (uint j = 0; j < p.d; ++j) {
        float v = f[fbase + j * p.hw];
        for (uint r = 0; r < ROWS; ++r) acc[r] += w[row[r] + j] * v;
    }
    uint xbase = n * 4 * p.hw + pix;
    for (uint j = 0; j < 4; ++j) {
        float v = x[xbase + j * p.hw];
        for (uint r = 0; r < ROWS; ++r) acc[r] += w[row[r] + p.d + j] * v;
    }
    for (uint r = 0; r < ROWS; ++r) {
        if (i0 + r < p.d) y[(n * p.d + i0 + r) * p.hw + pix] = acc[r];
    }
}
