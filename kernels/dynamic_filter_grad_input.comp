#version 450
// Dynamic 1x1 filter, gradient of the inputs: din[n,j,p] = sum_i W[n,i,j] * dy[n,i,p]
// for j < D + 4; j < D goes to df[n,j,p], j >= D to dx[n,j-D,p]. One invocation
// computes ROWS consecutive input channels j of one pixel. Grid: x = pixel groups,
// y = blocks of ROWS input channels, z = pairs n.
#include "common.glsl"
#define ROWS 8
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Wt { float w[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Df { float df[]; };
layout(set = 0, binding = 3) writeonly buffer Dx { float dx[]; };
layout(push_constant) uniform Push { uint d; uint hw; } p;

void main() {
    uint pix = gl_WorkGroupID.x * WG_SIZE + gl_LocalInvocationID.x;
    uint j0 = gl_WorkGroupID.y * ROWS;
    uint n = gl_WorkGroupID.z;
    if (pix >= p.hw) return;
    uint k = p.d + 4;
    uint wbase = n * p.d * k;
    // Columns past D+4 (the last block) repeat column D+3; their results are not stored.
    uint col[ROWS];
    float acc[ROWS];
    for (uint r = 0; r < ROWS; ++r) {
        col[r] = wbase + min(j0 + r, k - 1);
        acc[r] = 0.0;
    }
    uint ybase = n * p.d * p.hw + pix;
    for (uint i = 0; i < p.d; ++i) {
        float v = dy[ybase + i * p.hw];
        for (uint r = 0; r < ROWS; ++r) acc[r] += w[col[r] + i * k] * v;
    }
    for (uint r = 0; r < ROWS; ++r) {
        uint j = j0 + r;
        if (j < p.d) df[(n * p.d + j) * p.hw + pix] = acc[r];
        else if (j < k) dx[(n * 4 + j - p.d) * p.hw + pix] = acc[r];
    }
}
