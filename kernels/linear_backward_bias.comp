#version 450
// Bias gradient of a linear layer: db[j] = sum over rows b < B of dy[b, j], one
// invocation per column j, summed in blocks of 16 rows (as the matmul's K-tiles).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 1) writeonly buffer Db { float db[]; };
layout(push_constant) uniform Push { uint rows; uint columns; } p;

void main() {
    uint j = linear_index();
    if (j >= p.columns) return;
    float acc = 0.0;
    for (uint b0 = 0; b0 < p.rows; b0 += 16) {
        float part = 0.0;
        for (uint b = b0; b < min(b0 + 16, p.rows); ++b) part += dy[b * p.columns + j];
        acc += part;
    }
    db[j] = acc;
}
