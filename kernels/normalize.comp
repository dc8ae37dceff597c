#version 450
// Per-view normalisation of the network input's channel 0 (d_lq), for x [N, C, H, W]:
//   stats: one workgroup per view n computes the mean of channel 0 over its H*W
//          pixels, then the population std (mean of squared deviations, two passes),
//          clamped below at min_std; stats[2n] = mean, stats[2n + 1] = std.
//   apply: out = x, except channel 0: (x - mean) / std.
//! variant stats: STATS
//! variant apply: APPLY
#include "stats.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
#if defined(STATS)
layout(set = 0, binding = 1) writeonly buffer Stats { float stats[]; };
#elif defined(APPLY)
layout(set = 0, binding = 1) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 2) writeonly buffer Out { float out_[]; };
#else
#error "normalize.comp needs STATS or APPLY"
#endif
layout(push_constant) uniform Push { uint total; uint hw; uint channels; uint views; float min_std; } p;

void main() {
#if defined(STATS)
    uint n = workgroup_index();
    if (n >= p.views) return;
    uint base = n * p.channels * p.hw;
    float acc;
    STRIDED_SUM(float, acc, p.hw, x[base + i]);
    float mean = workgroup_sum(acc) / float(p.hw);
    STRIDED_SUM(float, acc, p.hw, (x[base + i] - mean) * (x[base + i] - mean));
    float var = workgroup_sum(acc) / float(p.hw);
    if (gl_LocalInvocationID.x == 0) {
        stats[2 * n] = mean;
        stats[2 * n + 1] = max(sqrt(var), p.min_std);
    }
#else
    uint i = linear_index();
    if (i >= p.total) return;
    uint n = i / (p.channels * p.hw);
    bool depth = (i / p.hw) % p.channels == 0;
    out_[i] = depth ? (x[i] - stats[2 * n]) / stats[2 * n + 1] : x[i];
#endif
}
