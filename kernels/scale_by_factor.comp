#version 450
// Scaling by a value that lives on the device (no host round trip), f = factor[index]:
//   inplace:   x[i] *= f                (gradient clipping)
//   into:      y[i] = alpha · f · x[i]  (backward of a product with a device scalar)
//   broadcast: y[i] = alpha · f         (backward of a sum)
//! variant inplace: INPLACE
//! variant into: INTO
//! variant broadcast: BROADCAST
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Factor { float factor[]; };
#if defined(INPLACE)
layout(set = 0, binding = 1) buffer X { float x[]; };
#elif defined(INTO)
layout(set = 0, binding = 1) readonly buffer X { float x[]; };
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
#else
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
#endif
layout(push_constant) uniform Push { uint n; uint index; float alpha; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float f = factor[p.index];
#if defined(INPLACE)
    x[i] *= f;
#elif defined(INTO)
    y[i] = p.alpha * f * x[i];
#else
    y[i] = p.alpha * f;
#endif
}
