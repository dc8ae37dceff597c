#version 450
// Inverse-depth warp, backward with respect to the target's inverse depth: one
// invocation per (target view, pixel) gathers over the view's pairs (pairs are
// stored target-major, `per_target` each), so no atomics are needed. Two optional
// paths: through the reprojected inverse depth d̃ = x_n(4)/x_n(3), and through the
// sampling position p_n (the bilinear sample's gradient). x_n is linear in d with
// slope T_{n,t}[:, 3]. One dispatch adds the target's pairs [k_begin, k_end), with
// `resume` to the previous range's sum in didepth (a target's pairs are split into
// ranges on the host: the loop limit in common.glsl).
#include "warp_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 2) readonly buffer Src { float src[]; };          // [N, C, H, W]
layout(set = 0, binding = 3) readonly buffer Idepth { float idepth[]; };    // [N, 1, H, W]
layout(set = 0, binding = 4) readonly buffer Dwarped { float dwarped[]; };  // [P, C, H, W]
layout(set = 0, binding = 5) readonly buffer Dreproj { float dreproj[]; };  // [P, 1, H, W]
layout(set = 0, binding = 6) buffer Didepth { float didepth[]; };           // [N, 1, H, W]
layout(push_constant) uniform Push {
    uint channels; uint height; uint width; float scale;
    uint per_target; uint through_reproj; uint through_position;
    uint k_begin; uint k_end; uint resume;
} p;

void main() {
    uint hw = p.height * p.width;
    uint pixel = gl_GlobalInvocationID.x;
    uint t = gl_WorkGroupID.y;
    if (pixel >= hw) return;
    float d = idepth[t * hw + pixel];
    float grad = p.resume != 0 ? didepth[t * hw + pixel] : 0.0;
    for (uint k = p.k_begin; k < p.k_end; ++k) {
        uint q = t * p.per_target + k;
        uint n = pairs[2 * q + 1];
        Projection r = project_pair(q, pixel / p.width, pixel % p.width, d, p.scale);
        if (!r.front) continue;
        uint g = 24 * q;
        vec4 slope = vec4(geometry[g + 11], geometry[g + 15], geometry[g + 19], geometry[g + 23]);
        float z = r.xn.z;
        if (p.through_reproj != 0) grad += dreproj[q * hw + pixel] * (slope.w * z - r.xn.w * slope.z) / (z * z);
        if (p.through_position != 0) {
            vec2 dp = vec2(geometry[g + 4] * p.scale * (slope.x * z - r.xn.x * slope.z),
                           geometry[g + 5] * p.scale * (slope.y * z - r.xn.y * slope.z)) / (z * z);
            vec2 base = floor(r.p);
            vec2 f = r.p - base;
            int x0 = int(base.x), y0 = int(base.y);
            // d(weight)/d(f.x) and d(weight)/d(f.y) of the four taps.
            float wx[4] = float[4](-(1.0 - f.y), 1.0 - f.y, -f.y, f.y);
            float wy[4] = float[4](-(1.0 - f.x), -f.x, 1.0 - f.x, f.x);
            for (int k2 = 0; k2 < 4; ++k2) {
                int x = x0 + (k2 & 1), y = y0 + (k2 >> 1);
                if (x < 0 || y < 0 || x >= int(p.width) || y >= int(p.height)) continue;
                float dot_c = 0.0;
                for (uint c = 0; c < p.channels; ++c) {
                    dot_c += dwarped[(q * p.channels + c) * hw + pixel] * src[((n * p.channels + c) * p.height + uint(y)) * p.width + uint(x)];
                }
                grad += dot_c * (wx[k2] * dp.x + wy[k2] * dp.y);
            }
        }
    }
    didepth[t * hw + pixel] = grad;
}
