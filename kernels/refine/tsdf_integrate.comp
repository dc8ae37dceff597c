#version 450
// Projective TSDF integration of one view (src/refine/tsdf/integrate.rs), one
// invocation per voxel of the blocks list[first .. first + count]: the blocks the
// view's segments reached that lie in one page of the pool (pool indices page_base ..
// page_base + page size, the page bound as `Voxels`). The list holds each block once,
// so each invocation reads and writes only its own voxel and the result does not
// depend on scheduling. The voxel centre is
// projected into the view; the nearest pixel (floor(u + 0.5), floor(v + 0.5)) gives z =
// 1/d; sdf = z − z_voxel along the optical axis. No depth, behind the camera, outside
// the image or sdf < −τ: the voxel is left as it is. Otherwise tsdf = min(1, sdf/τ)
// joins the running average with weight 1 (the stored weight capped at max_weight),
// and so does the pixel's colour where the view has one.
//
// Voxel record (8 bytes): word 0 = tsdf as i16 (round(tsdf · 32767)) | weight u16 << 16;
// word 1 = r | g << 8 | b << 16, each round(c · 255). Rounding is floor(x + 0.5).
#include "common.glsl"
#include "tsdf_common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Depth { float idepth[]; };   // [H·W]
layout(set = 0, binding = 1) readonly buffer Colour { float colour[]; };  // [H·W, 3] (unused without colour)
layout(set = 0, binding = 2) readonly buffer Coords { int coords[]; };    // [capacity, 3]
layout(set = 0, binding = 3) readonly buffer List { uint list[]; };       // pool indices, grouped by page
layout(set = 0, binding = 4) buffer Voxels { uvec2 voxels[]; };           // [page blocks, 512]: one page
layout(push_constant) uniform Push {
    vec4 row0;        // camera_from_world rows (rotation, translation in w)
    vec4 row1;
    vec4 row2;
    vec4 intrinsics;  // fx, fy, cx, cy
    uint width;
    uint height;
    float min_idepth;
    float truncation;
    float voxel_size;
    uint count;       // blocks of this dispatch
    uint max_weight;
    uint has_colour;
    uint first;       // their first entry in list
    uint page_base;   // the pool index of the page's first block
} p;

void main() {
    uint u = linear_index();
    if (u >= p.count * uint(BLOCK_VOXELS)) return;
    uint b = list[p.first + (u >> 9)], l = u & 511u;
    uint v = (b - p.page_base) * uint(BLOCK_VOXELS) + l;
    ivec3 g = ivec3(coords[3u * b], coords[3u * b + 1u], coords[3u * b + 2u]) * BLOCK_SIDE +
              ivec3(l & 7u, (l >> 3) & 7u, l >> 6);
    vec3 pw = (vec3(g) + 0.5) * p.voxel_size;
    vec3 pc = vec3(dot(p.row0.xyz, pw) + p.row0.w, dot(p.row1.xyz, pw) + p.row1.w, dot(p.row2.xyz, pw) + p.row2.w);
    if (!(pc.z > 0.0)) return;
    float fj = floor(p.intrinsics.x * pc.x / pc.z + p.intrinsics.z + 0.5);
    float fi = floor(p.intrinsics.y * pc.y / pc.z + p.intrinsics.w + 0.5);
    if (!(fj >= 0.0 && fi >= 0.0 && fj < float(p.width) && fi < float(p.height))) return;
    uint px = uint(fi) * p.width + uint(fj);
    float d = idepth[px];
    if (!(d > 0.0) || isinf(d) || d < p.min_idepth) return;
    float sdf = 1.0 / d - pc.z;
    if (sdf < -p.truncation) return;
    float t = min(1.0, sdf / p.truncation);

    uvec2 old = voxels[v];
    uint w_old = old.x >> 16;
    float w = float(w_old);
    float t_old = float(int(old.x << 16) >> 16) / 32767.0;
    float t_new = (t_old * w + t) / (w + 1.0);
    int q = int(clamp(floor(t_new * 32767.0 + 0.5), -32767.0, 32767.0));
    uint w_new = min(w_old + 1u, p.max_weight);
    uint rgb = old.y;
    if (p.has_colour != 0u) {
        vec3 c_old = vec3(float(old.y & 255u), float((old.y >> 8) & 255u), float((old.y >> 16) & 255u)) / 255.0;
        vec3 c_new = vec3(colour[3u * px], colour[3u * px + 1u], colour[3u * px + 2u]);
        uvec3 qc = uvec3(clamp(floor((c_old * w + c_new) / (w + 1.0) * 255.0 + 0.5), 0.0, 255.0));
        rgb = qc.x | (qc.y << 8) | (qc.z << 16);
    }
    voxels[v] = uvec2((uint(q) & 0xFFFFu) | (w_new << 16), rgb);
}
