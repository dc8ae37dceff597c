#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Pixel shuffle backward (the inverse permutation, a pixel unshuffle), one
// invocation per element of dx:
//   dx[n, c*r*r + i*r + j, h, w] = dy[n, c, h*r + i, w*r + j]
// for dx of shape [N, C*r*r, H, W] and dy of shape [N, C, H*r, W*r]. The factor is a
// specialization constant.
#include "common.glsl"
layout(constant_id = 0) const uint R = 2;
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer dy;  // a gather on lavapipe, not a per-lane loop
layout(set = 0, binding = 1) writeonly buffer Dx { float dx[]; };
// Heights and widths of dy (H*r, W*r) and of dx (H, W).
layout(push_constant) uniform Push { uint total; uint out_height; uint out_width; uint in_height; uint in_width; } p;

void main() {
    uint o = linear_index();
    if (o >= p.total) return;
    uint row = o / p.in_width;             // (n*C*r² + k) * H + h
    uint w = o - row * p.in_width;
    uint nk = row / p.in_height;           // (n*C + c)*r² + k, k = i*r + j
    uint h = row - nk * p.in_height;
    uint k = nk % (R * R);
    uint oh = h * R + k / R;
    uint ow = w * R + k % R;
    dx[o] = texelFetch(dy, int(((nk / (R * R)) * p.out_height + oh) * p.out_width + ow)).x;
}
