#version 450
// Occlusion test at scale s (MODEL.md): the pixel of the target is seen unoccluded
// by the source iff the warp is valid ∧ id_t ≠ 0 ∧ the source's id at the pixel
// nearest to 2^s · p_n, in its FULL-resolution id image, equals id_t. The target's
// ids come sub-sampled to scale s (stride 2^s). Output 1.0 or 0.0.
#include "warp_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 2) readonly buffer Idepth { float idepth[]; };    // [N, 1, H, W] at scale s
layout(set = 0, binding = 3) readonly buffer IdsT { uint ids_t[]; };        // [N, 1, H, W] at scale s
layout(set = 0, binding = 4) readonly buffer IdsFull { uint ids_full[]; };  // [N, 1, H0, W0]
layout(set = 0, binding = 5) writeonly buffer Mask { float mask[]; };       // [P, 1, H, W]
layout(push_constant) uniform Push { uint height; uint width; uint full_height; uint full_width; float scale; } p;

void main() {
    uint hw = p.height * p.width;
    uint pixel = gl_GlobalInvocationID.x;
    uint q = gl_WorkGroupID.y;
    if (pixel >= hw) return;
    uint t = pairs[2 * q], n = pairs[2 * q + 1];
    uint id = ids_t[t * hw + pixel];
    Projection r = project_pair(q, pixel / p.width, pixel % p.width, idepth[t * hw + pixel], p.scale);
    bool seen = false;
    if (id != 0u && r.front && inside(r.p, p.width, p.height)) {
        vec2 full = r.p / p.scale;  // 2^s · p_n
        uint x = min(uint(floor(full.x + 0.5)), p.full_width - 1);
        uint y = min(uint(floor(full.y + 0.5)), p.full_height - 1);
        seen = ids_full[(n * p.full_height + y) * p.full_width + x] == id;
    }
    mask[q * hw + pixel] = seen ? 1.0 : 0.0;
}
