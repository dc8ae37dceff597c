#version 450
// Resolve pass: one invocation per pixel. Where the winning triangle of the
// visibility pass belongs to this chunk, writes the view's features — inverse depth
// of the triangle's plane, colour (perspective-correct barycentric), face normal in
// the camera frame facing the camera, triangle area in m² — in MODEL.md's channel
// order [d, r, g, b, nx, ny, nz, area], and the triangle's id. Other pixels are left
// as they are (cleared to 0 = background before the first chunk).
//! variant atomic64: ATOMIC64
//! variant index32: INDEX32
#if defined(ATOMIC64)
#extension GL_ARB_gpu_shader_int64 : require
#endif
#include "raster_common.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 0) readonly buffer Triangles { float tri[]; };
layout(set = 0, binding = 1) readonly buffer Colors { float color[]; };
layout(set = 0, binding = 2) readonly buffer Ids { uint tri_id[]; };
#if defined(ATOMIC64)
layout(set = 0, binding = 3) readonly buffer Visibility { uint64_t vis[]; };
#else
layout(set = 0, binding = 3) readonly buffer Index { uint index_[]; };
#endif
layout(set = 0, binding = 4) writeonly buffer Features { float features[]; };
layout(set = 0, binding = 5) writeonly buffer OutIds { uint out_id[]; };

void main() {
    uint pixel = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    uint hw = p.width * p.height;
    if (pixel >= hw) return;
#if defined(ATOMIC64)
    uint64_t key = vis[pixel];
    if (key == ~uint64_t(0)) return;
    uint winner = uint(key & 0xffffffffUL);
#else
    uint winner = index_[pixel];
    if (winner == 0xffffffffu) return;
#endif
    if (winner < p.base || winner - p.base >= p.count) return;
    uint t = winner - p.base;
    vec3 v[3];
    for (int k = 0; k < 3; ++k) v[k] = to_camera(vec3(tri[9 * t + 3 * k], tri[9 * t + 3 * k + 1], tri[9 * t + 3 * k + 2]));
    vec3 n = cross(v[1] - v[0], v[2] - v[0]);
    vec3 r = pixel_ray(pixel / p.width, pixel % p.width);
    float denom = dot(n, r);
    float d = dot(n, v[0]);
    float idepth = denom / d;
    vec3 x = r / idepth;
    // Barycentrics of the surface point, from the sub-triangle areas along n.
    float nn = dot(n, n);
    float b0 = dot(cross(v[1] - x, v[2] - x), n) / nn;
    float b1 = dot(cross(v[2] - x, v[0] - x), n) / nn;
    float b2 = 1.0 - b0 - b1;
    vec3 c = b0 * vec3(color[9 * t], color[9 * t + 1], color[9 * t + 2])
           + b1 * vec3(color[9 * t + 3], color[9 * t + 4], color[9 * t + 5])
           + b2 * vec3(color[9 * t + 6], color[9 * t + 7], color[9 * t + 8]);
    vec3 normal = normalize(n);
    if (dot(normal, x) > 0.0) normal = -normal;  // face the camera
    float area = 0.5 * sqrt(nn);
    uint base = p.view * 8 * hw + pixel;
    features[base] = idepth;
    features[base + hw] = c.r;
    features[base + 2 * hw] = c.g;
    features[base + 3 * hw] = c.b;
    features[base + 4 * hw] = normal.x;
    features[base + 5 * hw] = normal.y;
    features[base + 6 * hw] = normal.z;
    features[base + 7 * hw] = area;
    out_id[p.view * hw + pixel] = tri_id[t];
}
