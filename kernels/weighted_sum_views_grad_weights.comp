#version 450
// Weighted sum of views, gradient of the weights:
//   da[v,n,p] = sum over c (in order) of dout[n,c,p] * g[v,n,c,p].
// One invocation per (v, n, p); sizes as in weighted_sum_views.comp. One dispatch adds
// the channels [begin, end), with `resume` to the previous range's sum in da.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer G { float g[]; };
layout(set = 0, binding = 1) readonly buffer Dout { float dout[]; };
layout(set = 0, binding = 2) buffer Da { float da[]; };
layout(push_constant) uniform Push { uint views; uint total; uint chw; uint hw; uint nhw; uint begin; uint end; uint resume; } p;

void main() {
    uint e = linear_index();
    if (e >= p.views * p.nhw) return;
    uint v = e / p.nhw;
    uint pos = e % p.nhw;
    uint base = (pos / p.hw) * p.chw + pos % p.hw;
    float acc = p.resume != 0 ? da[e] : 0.0;
    for (uint c = p.begin; c < p.end; ++c) {
        uint idx = base + c * p.hw;
        acc += dout[idx] * g[v * p.total + idx];
    }
    da[e] = acc;
}
