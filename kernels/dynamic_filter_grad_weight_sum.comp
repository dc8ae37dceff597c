#version 450
// Dynamic 1x1 filter, gradient of the filters, second pass:
//   dw[n, e] = sum over chunks c, in order, of partial[n, c, e]   (e = i*(D+4) + j).
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Partial { float partial[]; };
layout(set = 0, binding = 1) writeonly buffer Dw { float dw[]; };
// per_pair = D * (D + 4)
layout(push_constant) uniform Push { uint total; uint per_pair; uint chunks; } p;

void main() {
    uint idx = linear_index();
    if (idx >= p.total) return;
    uint n = idx / p.per_pair;
    uint e = idx % p.per_pair;
    uint base = n * p.chunks * p.per_pair + e;
    float acc = 0.0;
    for (uint c = 0; c < p.chunks; ++c) acc += partial[base + c * p.per_pair];
    dw[idx] = acc;
}
