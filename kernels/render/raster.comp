#version 450
// Visibility pass: one invocation per triangle and block. The triangle is moved to the
// camera frame, clipped against the near plane (so triangles crossing it are kept),
// projected, and every pixel centre inside it (both faces, edges inclusive) within
// block block_base + gl_WorkGroupID.z of its bounding box gets the key
// (depth, global triangle index) through an atomic minimum: the nearest surface wins,
// and at equal depth the smallest index, so the result is deterministic. The blocks
// bound each invocation's loop iterations (llvmpipe's limit, see common.glsl).
//   atomic64: one 64-bit atomicMin of (depth bits << 32 | index)
//   depth32 then index32: the fallback for devices without 64-bit atomics — the
//   nearest depth first, then the smallest index among the triangles at that depth.
//! variant atomic64: ATOMIC64
//! variant depth32: DEPTH32
//! variant index32: INDEX32
#if defined(ATOMIC64)
#extension GL_EXT_shader_atomic_int64 : require
#extension GL_ARB_gpu_shader_int64 : require
#endif
#include "raster_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 0) readonly buffer Triangles { float tri[]; };
#if defined(ATOMIC64)
layout(set = 0, binding = 1) buffer Visibility { uint64_t vis[]; };
#else
layout(set = 0, binding = 1) buffer Depth { uint depth[]; };
#endif
#if defined(INDEX32)
layout(set = 0, binding = 2) buffer Index { uint index_[]; };
#endif

vec3 plane_n;
float plane_d;
uint triangle;

void cover(uint i, uint j) {
    vec3 r = pixel_ray(i, j);
    float denom = dot(plane_n, r);
    if (denom == 0.0) return;
    float z = plane_d / denom;
    if (!(z >= p.near_z && z <= p.far_z)) return;
    uint pixel = i * p.width + j;
    uint zbits = floatBitsToUint(z);  // positive floats order like their bits
#if defined(ATOMIC64)
    atomicMin(vis[pixel], (uint64_t(zbits) << 32) | uint64_t(triangle));
#elif defined(DEPTH32)
    atomicMin(depth[pixel], zbits);
#else
    if (depth[pixel] == zbits) atomicMin(index_[pixel], triangle);
#endif
}

float edge(vec2 a, vec2 b, vec2 q) {
    return (b.x - a.x) * (q.y - a.y) - (b.y - a.y) * (q.x - a.x);
}

// `split`: the edge a-b is the diagonal the clipped quad was split along, shared with
// the first piece as its edge b-a. A pixel on it passes if either piece's f32 edge
// function says so, so that no pixel along the diagonal is lost to both pieces'
// different rounding (coverage elsewhere is as before).
void raster_projected(vec2 a, vec2 b, vec2 c, bool split) {
    float area = edge(a, b, c);
    if (area == 0.0) return;
    float s = sign(area);  // both faces are visible
    vec2 lo = min(a, min(b, c)), hi = max(a, max(b, c));
    int j0 = max(int(ceil(lo.x)), 0), j1 = min(int(floor(hi.x)), int(p.width) - 1);
    int i0 = max(int(ceil(lo.y)), 0), i1 = min(int(floor(hi.y)), int(p.height) - 1);
    if (i0 > i1 || j0 > j1) return;
    // This invocation's block of the (clipped) bounding box: block k of
    // block_rows x block_cols pixels, row-major from the box's corner.
    uint block_x = uint(j1 - j0) / p.block_cols + 1u;
    uint k = p.block_base + gl_WorkGroupID.z;
    int bi = i0 + int((k / block_x) * p.block_rows), bj = j0 + int((k % block_x) * p.block_cols);
    if (bi > i1) return;
    i0 = bi;
    i1 = min(i1, bi + int(p.block_rows) - 1);
    j0 = bj;
    j1 = min(j1, bj + int(p.block_cols) - 1);
    for (int i = i0; i <= i1; ++i) {
        for (int j = j0; j <= j1; ++j) {
            vec2 q = vec2(j, i);
            bool ab = s * edge(a, b, q) >= 0.0 || (split && s * edge(b, a, q) <= 0.0);
            if (ab && s * edge(b, c, q) >= 0.0 && s * edge(c, a, q) >= 0.0) cover(uint(i), uint(j));
        }
    }
}

vec2 project(vec3 v) {
    return vec2(p.fx * v.x / v.z + p.cx, p.fy * v.y / v.z + p.cy);
}

void main() {
    uint t = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    if (t >= p.count) return;
    triangle = p.base + t;
    vec3 v[3];
    for (int k = 0; k < 3; ++k) v[k] = to_camera(vec3(tri[9 * t + 3 * k], tri[9 * t + 3 * k + 1], tri[9 * t + 3 * k + 2]));
    plane_n = cross(v[1] - v[0], v[2] - v[0]);
    plane_d = dot(plane_n, v[0]);
    if (plane_n == vec3(0.0)) return;
    // Sutherland–Hodgman against z >= near: at most 4 vertices.
    vec3 poly[4];
    int count = 0;
    for (int k = 0; k < 3; ++k) {
        vec3 a = v[k], b = v[(k + 1) % 3];
        bool a_in = a.z >= p.near_z, b_in = b.z >= p.near_z;
        if (a_in) poly[count++] = a;
        if (a_in != b_in) poly[count++] = mix(a, b, (p.near_z - a.z) / (b.z - a.z));
    }
    if (count < 3) return;
    vec2 q0 = project(poly[0]);
    raster_projected(q0, project(poly[1]), project(poly[2]), false);
    if (count == 4) raster_projected(q0, project(poly[2]), project(poly[3]), true);
}
