#version 450
// Inverse-depth warp, forward: one invocation per (target pixel, pair). Samples the
// source view's C-channel map bilinearly at p_n (taps outside the image contribute
// zero; everything is zero behind the camera), and writes the reprojected inverse
// depth x_n(4)/x_n(3), the point x_n and the validity mask (in front ∧ inside). One
// dispatch samples the channels [c_begin, c_end) (many channels are split into ranges
// on the host: the loop limit in common.glsl); the first also writes the rest.
#include "warp_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 2) readonly buffer Src { float src[]; };        // [N, C, H, W]
layout(set = 0, binding = 3) readonly buffer Idepth { float idepth[]; };  // [N, 1, H, W]
layout(set = 0, binding = 4) writeonly buffer Warped { float warped[]; }; // [P, C, H, W]
layout(set = 0, binding = 5) writeonly buffer Reproj { float reproj[]; }; // [P, 1, H, W]
layout(set = 0, binding = 6) writeonly buffer Xn { float xn[]; };         // [P, 4, H, W]
layout(set = 0, binding = 7) writeonly buffer Valid { float valid[]; };   // [P, 1, H, W]
layout(push_constant) uniform Push { uint channels; uint height; uint width; float scale; uint c_begin; uint c_end; } p;

void main() {
    uint hw = p.height * p.width;
    uint pixel = gl_GlobalInvocationID.x;
    uint q = gl_WorkGroupID.y;
    if (pixel >= hw) return;
    uint t = pairs[2 * q], n = pairs[2 * q + 1];
    uint i = pixel / p.width, j = pixel % p.width;
    Projection r = project_pair(q, i, j, idepth[t * hw + pixel], p.scale);
    if (p.c_begin == 0) {
        for (int k = 0; k < 4; ++k) xn[(4 * q + k) * hw + pixel] = r.xn[k];
        reproj[q * hw + pixel] = r.front ? r.xn.w / r.xn.z : 0.0;
        valid[q * hw + pixel] = (r.front && inside(r.p, p.width, p.height)) ? 1.0 : 0.0;
    }
    // Bilinear taps (x0, y0) .. (x0 + 1, y0 + 1), zero outside.
    vec2 base = floor(r.p);
    vec2 f = r.p - base;
    int x0 = int(base.x), y0 = int(base.y);
    float w[4] = float[4]((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    for (uint c = p.c_begin; c < p.c_end; ++c) {
        float acc = 0.0;
        if (r.front) {
            for (int k = 0; k < 4; ++k) {
                int x = x0 + (k & 1), y = y0 + (k >> 1);
                if (x >= 0 && y >= 0 && x < int(p.width) && y < int(p.height)) acc += w[k] * src[((n * p.channels + c) * p.height + uint(y)) * p.width + uint(x)];
            }
        }
        warped[(q * p.channels + c) * hw + pixel] = acc;
    }
}
