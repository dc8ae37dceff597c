#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// The second pass of the chunked weight gradients (dynamic filter, conv2d):
//   out[n, e] = sum over chunks c, in order, of partial[n, c, e],
// deterministic (the chunks' partial sums are added in a fixed order). The partial
// sums are read through a texel view (on lavapipe a gather, not a loop over the lanes).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer Partial;
layout(set = 0, binding = 1) writeonly buffer Out { float out_sum[]; };
layout(push_constant) uniform Push { uint total; uint per_item; uint chunks; } p;

void main() {
    uint idx = linear_index();
    if (idx >= p.total) return;
    uint n = idx / p.per_item;
    uint e = idx % p.per_item;
    uint base = n * p.chunks * p.per_item + e;
    float acc = 0.0;
    for (uint c = 0; c < p.chunks; ++c) acc += texelFetch(Partial, int(base + c * p.per_item)).x;
    out_sum[idx] = acc;
}
