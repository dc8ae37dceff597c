#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// The ELU part of norm_elu's backward, from the saved output (α = 1): the gradient at
// the sum, dv = dy for y > 0 and dy·(y + 1) = dy·eᵛ otherwise. The group norms'
// backwards take it from there.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer y;
layout(set = 0, binding = 1) uniform textureBuffer dy;
layout(set = 0, binding = 2) writeonly buffer Dv { float dv[]; };
layout(push_constant) uniform Push { uint n; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float v = texelFetch(y, int(i)).x, g = texelFetch(dy, int(i)).x;
    dv[i] = v > 0.0 ? g : g * (v + 1.0);
}
