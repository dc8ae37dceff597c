#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// scale: y[i] = alpha * x[i];  axpy: y[i] += alpha * x[i]. x is read through a texel
// view (on lavapipe a gather; a storage-buffer load is a loop over the lanes).
//! variant scale: SCALE
//! variant accumulate: ACCUMULATE
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) uniform textureBuffer X;
#if defined(ACCUMULATE)
layout(set = 0, binding = 1) buffer Y { float y[]; };
#else
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
#endif
layout(push_constant) uniform Push { uint n; float alpha; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
#if defined(ACCUMULATE)
    y[i] = fma(p.alpha, texelFetch(X, int(i)).x, y[i]);
#else
    y[i] = p.alpha * texelFetch(X, int(i)).x;
#endif
}
