#version 450
// Scale-back of the network output by each view's std of d_lq: out = std[n] * x for
// x [N, C, H, W] (stats[2n + 1] from normalize_stats). Its backward is the same map on
// the gradient (d_in = std * d_out), so both directions use this kernel.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 2) writeonly buffer Out { float out_[]; };
layout(push_constant) uniform Push { uint total; uint per_view; } p;

void main() {
    uint i = linear_index();
    if (i >= p.total) return;
    out_[i] = stats[2 * (i / p.per_view) + 1] * x[i];
}
