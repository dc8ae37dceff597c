#version 450
// Weighted sum of V candidate maps: out[n,c,p] = sum over v of a[v,n,p] * g[v,n,c,p],
// with a [V, N, 1, H, W], g [V, N, C, H, W] and out [N, C, H, W] (flat: total = N*C*H*W
// outputs, chw = C*H*W, hw = H*W, nhw = N*H*W). One dispatch adds the views
// [begin, end), with `resume` to the previous range's sum in out (many views are split
// into ranges on the host: the loop limit in common.glsl).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer A { float a[]; };
layout(set = 0, binding = 1) readonly buffer G { float g[]; };
layout(set = 0, binding = 2) buffer Out { float out_[]; };
layout(push_constant) uniform Push { uint views; uint total; uint chw; uint hw; uint nhw; uint begin; uint end; uint resume; } p;

void main() {
    uint idx = linear_index();
    if (idx >= p.total) return;
    uint pos = (idx / p.chw) * p.hw + idx % p.hw;
    float acc = p.resume != 0 ? out_[idx] : 0.0;
    for (uint v = p.begin; v < p.end; ++v) acc += a[v * p.nhw + pos] * g[v * p.total + idx];
    out_[idx] = acc;
}
