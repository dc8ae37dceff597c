#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Subsampling by a stride s (src/ops/subsample.rs), one invocation per output element:
//   forward:  y[n, c, i, j] = x[n, c, s·i, s·j]       (y [N, C, ⌈H/s⌉, ⌈W/s⌉])
//   backward: dx[n, c, h, w] = dy[n, c, h/s, w/s] where s divides h and w, else 0.
// The source is read through a texel view (on lavapipe a gather; a storage-buffer load
// that differs across lanes is a loop over them).
//! variant forward: FORWARD
//! variant backward: BACKWARD
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer SRC;
layout(set = 0, binding = 1) writeonly buffer Dst { float dst[]; };
// Sizes of the full-resolution side (h, w) and of the subsampled one (ho, wo).
layout(push_constant) uniform Push { uint total; uint stride; uint h; uint w; uint ho; uint wo; } p;

void main() {
    uint o = linear_index();
    if (o >= p.total) return;
#ifdef FORWARD
    uint j = o % p.wo;
    uint row = o / p.wo;                   // (n·C + c)·ho + i
    uint i = row % p.ho;
    uint nc = row / p.ho;
    dst[o] = texelFetch(SRC, int((nc * p.h + i * p.stride) * p.w + j * p.stride)).x;
#else
    uint x = o % p.w;
    uint row = o / p.w;                    // (n·C + c)·h + y
    uint y = row % p.h;
    uint nc = row / p.h;
    bool kept = x % p.stride == 0 && y % p.stride == 0;
    dst[o] = kept ? texelFetch(SRC, int((nc * p.ho + y / p.stride) * p.wo + x / p.stride)).x : 0.0;
#endif
}
