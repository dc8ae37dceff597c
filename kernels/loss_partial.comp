#version 450
// First pass of the losses: workgroup g covers elements [g*CHUNK, (g+1)*CHUNK) (CHUNK =
// WG_SIZE * ITEMS, clipped to n) and writes partial[2g] = the sum of its terms (the max
// for berhu_max) and partial[2g+1] = how many of its elements are in the loss's pixel
// set. Each invocation adds ITEMS strided elements, then the workgroup reduces pairwise
// in shared memory; loss_finish adds the groups in order, so results are deterministic.
//   berhu_max: |e| over the mask, e = pred - target (its max sets the berHu threshold)
//   berhu:     berHu(e) over the mask with c = stats[0]: |e| if |e| <= c, else
//              (e^2 + c^2) / (2c); c = 0 (no non-zero error) gives |e|
//   sobel:     (|Sx(e)| + |Sy(e)|) / 2 over the eroded mask (sobel_loss.glsl)
//   mean:      map over the mask
//! variant berhu_max: BERHU_MAX
//! variant berhu: BERHU
//! variant sobel: SOBEL
//! variant mean: MEAN
#include "common.glsl"
#define ITEMS 4
layout(local_size_x = WG_SIZE) in;

#if defined(MEAN)
layout(set = 0, binding = 0) readonly buffer Map { float map_[]; };
layout(set = 0, binding = 1) readonly buffer Mask { uint mask[]; };
layout(set = 0, binding = 2) writeonly buffer Partial { float partial[]; };
#else
layout(set = 0, binding = 0) readonly buffer Pred { float pred[]; };
layout(set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(set = 0, binding = 2) readonly buffer Mask { uint mask[]; };
#if defined(BERHU)
layout(set = 0, binding = 3) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 4) writeonly buffer Partial { float partial[]; };
#else
layout(set = 0, binding = 3) writeonly buffer Partial { float partial[]; };
#endif
#endif
// h, w: plane size (used by sobel only).
layout(push_constant) uniform Push { uint n; uint h; uint w; } p;

#if defined(SOBEL)
#include "sobel_loss.glsl"
#endif

shared float s_val[WG_SIZE];
shared float s_cnt[WG_SIZE];

// The term of element i; false where i is not in the pixel set.
bool term(uint i, out float t) {
    t = 0.0;
#if defined(SOBEL)
    float sx, sy;
    if (!sobel_at(i, sx, sy)) return false;
    t = 0.5 * (abs(sx) + abs(sy));
    return true;
#else
    if (mask[i] == 0u) return false;
#if defined(MEAN)
    t = map_[i];
#elif defined(BERHU_MAX)
    t = abs(pred[i] - target[i]);
#elif defined(BERHU)
    float a = abs(pred[i] - target[i]);
    float c = stats[0];
    t = (a <= c || c <= 0.0) ? a : (a * a + c * c) / (2.0 * c);
#else
#error "loss_partial.comp needs a variant"
#endif
    return true;
#endif
}

void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    uint base = group * (WG_SIZE * ITEMS);
    uint lid = gl_LocalInvocationID.x;
    // Groups past the end (the 2-D grid rounds up) leave together: barrier() stays uniform.
    if (base >= p.n) return;
    float acc = 0.0;
    float cnt = 0.0;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * WG_SIZE + lid;
        float t;
        if (i < p.n && term(i, t)) {
#if defined(BERHU_MAX)
            acc = max(acc, t);
#else
            acc += t;
#endif
            cnt += 1.0;
        }
    }
    s_val[lid] = acc;
    s_cnt[lid] = cnt;
    barrier();
    for (uint stride = WG_SIZE / 2; stride > 0; stride /= 2) {
        if (lid < stride) {
#if defined(BERHU_MAX)
            s_val[lid] = max(s_val[lid], s_val[lid + stride]);
#else
            s_val[lid] += s_val[lid + stride];
#endif
            s_cnt[lid] += s_cnt[lid + stride];
        }
        barrier();
    }
    if (lid == 0) {
        partial[2 * group] = s_val[0];
        partial[2 * group + 1] = s_cnt[0];
    }
}
