#version 450
// Pixel shuffle (PyTorch's channel order), one invocation per output element:
//   y[n, c, h*r + i, w*r + j] = x[n, c*r*r + i*r + j, h, w]
// for y of shape [N, C, H*r, W*r] and x of shape [N, C*r*r, H, W].
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
// Sizes of the output: channels C, height H*r, width W*r.
layout(push_constant) uniform Push { uint total; uint channels; uint height; uint width; uint r; } p;

void main() {
    uint o = linear_index();
    if (o >= p.total) return;
    uint ow = o % p.width;
    uint oh = (o / p.width) % p.height;
    uint nc = o / (p.width * p.height);  // n * C + c
    uint in_channel = nc * p.r * p.r + (oh % p.r) * p.r + ow % p.r;  // (n * C + c) * r² + i * r + j
    y[o] = x[(in_channel * (p.height / p.r) + oh / p.r) * (p.width / p.r) + ow / p.r];
}
