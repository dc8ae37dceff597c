#version 450
// Pixel shuffle backward (the inverse permutation, a pixel unshuffle), one
// invocation per element of dx:
//   dx[n, c*r*r + i*r + j, h, w] = dy[n, c, h*r + i, w*r + j]
// for dx of shape [N, C*r*r, H, W] and dy of shape [N, C, H*r, W*r].
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 1) writeonly buffer Dx { float dx[]; };
// Sizes of the output: channels C*r*r, height H, width W.
layout(push_constant) uniform Push { uint total; uint channels; uint height; uint width; uint r; } p;

void main() {
    uint o = linear_index();
    if (o >= p.total) return;
    uint w = o % p.width;
    uint h = (o / p.width) % p.height;
    uint nk = o / (p.width * p.height);  // n * C*r² + c * r² + i * r + j
    uint rr = p.r * p.r;
    uint k = nk % rr;
    uint oh = h * p.r + k / p.r;
    uint ow = w * p.r + k % p.r;
    dx[o] = dy[((nk / rr) * p.height * p.r + oh) * p.width * p.r + ow];
}
