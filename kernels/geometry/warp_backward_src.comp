#version 450
// Inverse-depth warp, backward with respect to the source map: one invocation per
// (target pixel, pair) scatters dwarped · (bilinear weight) into the four taps of the
// source view. Several pixels (and pairs) hit the same tap, so the adds are atomic:
//   atomic_float: atomicAdd on floats (VK_EXT_shader_atomic_float)
//   cas:          a compare-and-swap loop on the float's bits, for devices without it
// The order of the adds varies, so the result may differ in the last bits run to run.
// One dispatch scatters the channels [c_begin, c_end) (the loop limit, common.glsl).
//! variant atomic_float: ATOMIC_FLOAT
//! variant cas: CAS
#if defined(ATOMIC_FLOAT)
#extension GL_EXT_shader_atomic_float : require
#endif
#include "warp_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 2) readonly buffer Idepth { float idepth[]; };    // [N, 1, H, W]
layout(set = 0, binding = 3) readonly buffer Dwarped { float dwarped[]; };  // [P, C, H, W]
#if defined(ATOMIC_FLOAT)
layout(set = 0, binding = 4) buffer Dsrc { float dsrc[]; };                 // [N, C, H, W], zeroed
#else
layout(set = 0, binding = 4) buffer Dsrc { uint dsrc[]; };
#endif
layout(push_constant) uniform Push { uint channels; uint height; uint width; float scale; uint c_begin; uint c_end; } p;

void add(uint index, float value) {
#if defined(ATOMIC_FLOAT)
    atomicAdd(dsrc[index], value);
#else
    uint old = dsrc[index];
    for (;;) {
        uint seen = atomicCompSwap(dsrc[index], old, floatBitsToUint(uintBitsToFloat(old) + value));
        if (seen == old) break;
        old = seen;
    }
#endif
}

void main() {
    uint hw = p.height * p.width;
    uint pixel = gl_GlobalInvocationID.x;
    uint q = gl_WorkGroupID.y;
    if (pixel >= hw) return;
    uint t = pairs[2 * q], n = pairs[2 * q + 1];
    Projection r = project_pair(q, pixel / p.width, pixel % p.width, idepth[t * hw + pixel], p.scale);
    if (!r.front) return;
    vec2 base = floor(r.p);
    vec2 f = r.p - base;
    int x0 = int(base.x), y0 = int(base.y);
    float w[4] = float[4]((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    for (int k = 0; k < 4; ++k) {
        int x = x0 + (k & 1), y = y0 + (k >> 1);
        if (x < 0 || y < 0 || x >= int(p.width) || y >= int(p.height)) continue;
        for (uint c = p.c_begin; c < p.c_end; ++c) {
            float g = dwarped[(q * p.channels + c) * hw + pixel];
            if (g != 0.0) add(((n * p.channels + c) * p.height + uint(y)) * p.width + uint(x), w[k] * g);
        }
    }
}
