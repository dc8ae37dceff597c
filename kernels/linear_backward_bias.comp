#version 450
// Bias gradient of a linear layer: db[j] = sum over rows b < B of dy[b, j], one
// invocation per column j, summed in blocks of 16 rows (as the matmul's K-tiles). One
// dispatch adds the rows [row_begin, row_end) (row_begin a multiple of 16); with
// `resume` it starts from db, the previous range's sum, so that many rows split into
// ranges on the host (the loop limit in common.glsl) add up as one range would.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 1) buffer Db { float db[]; };
layout(push_constant) uniform Push { uint rows; uint columns; uint row_begin; uint row_end; uint resume; } p;

void main() {
    uint j = linear_index();
    if (j >= p.columns) return;
    float acc = p.resume != 0 ? db[j] : 0.0;
    for (uint b0 = p.row_begin; b0 < p.row_end; b0 += 16) {
        float part = 0.0;
        for (uint b = b0; b < min(b0 + 16, p.row_end); ++b) part += dy[b * p.columns + j];
        acc += part;
    }
    db[j] = acc;
}
