#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Pixel shuffle (PyTorch's channel order), one invocation per output element:
//   y[n, c, h*r + i, w*r + j] = x[n, c*r*r + i*r + j, h, w]
// for y of shape [N, C, H*r, W*r] and x of shape [N, C*r*r, H, W]. The factor is a
// specialization constant, so that its divisions are shifts for r = 2.
#include "common.glsl"
layout(constant_id = 0) const uint R = 2;
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer x;  // a gather on lavapipe, not a per-lane loop
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
// Heights and widths of the output (H*r, W*r) and of the input (H, W).
layout(push_constant) uniform Push { uint total; uint out_height; uint out_width; uint in_height; uint in_width; } p;

void main() {
    uint o = linear_index();
    if (o >= p.total) return;
    uint row = o / p.out_width;            // (n*C + c) * H*r + oh
    uint ow = o - row * p.out_width;
    uint nc = row / p.out_height;          // n*C + c
    uint oh = row - nc * p.out_height;
    uint in_channel = (nc * R + oh % R) * R + ow % R;  // (n*C + c)*r² + i*r + j
    y[o] = texelFetch(x, int((in_channel * p.in_height + oh / R) * p.in_width + ow / R)).x;
}
