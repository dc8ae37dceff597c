#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Group norm forward.
//   stats: one workgroup per (n, g) computes the mean of the group's
//          (C/groups)*H*W contiguous values, then the mean of squared deviations
//          from it (two passes, f32), and writes (mean, 1/sqrt(var + eps)).
//   apply: y = (x - mean) * rstd * gamma[c] + beta[c], one invocation per element.
// Inputs are read through texel buffers: on lavapipe a gather, not a per-lane loop.
//! variant stats: STATS
//! variant apply: APPLY
#include "stats.glsl"
layout(local_size_x = WG_SIZE) in;
#include "group_norm.glsl"

layout(set = 0, binding = 0) uniform textureBuffer x;
#if defined(STATS)
layout(set = 0, binding = 1) writeonly buffer Stats { float stats[]; };
#elif defined(APPLY)
layout(set = 0, binding = 1) uniform textureBuffer stats;
layout(set = 0, binding = 2) uniform textureBuffer gamma;
layout(set = 0, binding = 3) uniform textureBuffer beta;
layout(set = 0, binding = 4) writeonly buffer Y { float y[]; };
#else
#error "group_norm.comp needs STATS or APPLY"
#endif

#define load(t, i) texelFetch(t, int(i)).x

void main() {
#if defined(STATS)
    uint group = workgroup_index();
    // Whole workgroups past the end leave together: barriers stay uniform.
    if (group >= p.views * p.groups) return;
    uint count = p.group_channels * p.hw;
    uint base = group * count;
    float acc;
    STRIDED_SUM(float, acc, count, load(x, base + i));
    float mean = workgroup_sum(acc) / float(count);
    STRIDED_SUM(float, acc, count, (load(x, base + i) - mean) * (load(x, base + i) - mean));
    float var = workgroup_sum(acc) / float(count);
    if (gl_LocalInvocationID.x == 0) {
        stats[2 * group] = mean;
        stats[2 * group + 1] = inversesqrt(var + p.eps);
    }
#else
    uint i = linear_index();
    if (i >= p.total) return;
    uint nc = i / p.hw;
    uint n = nc / p.channels;
    uint c = nc - n * p.channels;
    uint group = n * p.groups + c / p.group_channels;
    float xhat = (load(x, i) - load(stats, 2 * group)) * load(stats, 2 * group + 1);
    y[i] = xhat * load(gamma, c) + load(beta, c);
#endif
}
