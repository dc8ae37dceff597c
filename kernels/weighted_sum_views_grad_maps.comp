#version 450
// Weighted sum of views, gradient of the maps: dg[v,n,c,p] = a[v,n,p] * dout[n,c,p].
// One invocation per element of g; sizes as in weighted_sum_views.comp.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer A { float a[]; };
layout(set = 0, binding = 1) readonly buffer Dout { float dout[]; };
layout(set = 0, binding = 2) writeonly buffer Dg { float dg[]; };
layout(push_constant) uniform Push { uint views; uint total; uint chw; uint hw; uint nhw; uint begin; uint end; uint resume; } p;

void main() {
    uint e = linear_index();
    if (e >= p.views * p.total) return;
    uint v = e / p.total;
    uint idx = e % p.total;
    dg[e] = a[v * p.nhw + (idx / p.chw) * p.hw + idx % p.hw] * dout[idx];
}
