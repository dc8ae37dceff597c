#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// Group norm forward.
//   stats: one workgroup per (n, g) reads the group's (C/groups)*H*W contiguous
//          values once and writes (mean, 1/sqrt(var + eps)). The sums of d = x - K
//          and of d² are taken together (one pass, one reduction), shifted by K, the
//          mean of the group's first WG_SIZE values: var = E[d²] - E[d]² loses to
//          cancellation only the bits of (mean - K)² / var, which that sample keeps
//          small, where an unshifted E[x²] - E[x]² would lose those of mean² / var.
//          With QUADS (groups of a multiple of 4 values) each fetch reads four
//          values, whose sums are pairwise (2 roundings more): on lavapipe a texel
//          fetch is a call per lane, so a quarter of the calls.
//   apply: y = (x - mean) * rstd * gamma[c] + beta[c], one invocation per element.
// Inputs are read through texel buffers: on lavapipe a gather, not a per-lane loop.
//! variant stats: STATS
//! variant stats_quads: STATS QUADS
//! variant apply: APPLY
#include "stats.glsl"
layout(local_size_x = WG_SIZE) in;
#include "group_norm.glsl"

#if defined(QUADS)
layout(set = 0, binding = 0) uniform textureBuffer x4;
#else
layout(set = 0, binding = 0) uniform textureBuffer x;
#endif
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

// (d, d²): both sums of the statistics from one load.
vec2 moments(float d) {
    return vec2(d, d * d);
}

// The sums of four values and of their squares, pairwise.
vec2 quad_moments(vec4 d) {
    vec4 s = d * d;
    return vec2((d.x + d.y) + (d.z + d.w), (s.x + s.y) + (s.z + s.w));
}

void main() {
#if defined(STATS)
    uint group = workgroup_index();
    // Whole workgroups past the end leave together: barriers stay uniform.
    if (group >= p.views * p.groups) return;
    uint count = p.group_channels * p.hw;
    uint base = group * count;
    uint lid = gl_LocalInvocationID.x;
    vec2 acc;
#if defined(QUADS)
    uint quads = count / 4;
    uint first = base / 4;
    float shift = workgroup_sum(lid < quads ? quad_moments(texelFetch(x4, int(first + lid))).x : 0.0) / float(4 * min(quads, WG_SIZE));
    STRIDED_SUM(vec2, acc, quads, quad_moments(texelFetch(x4, int(first + i)) - shift));
#else
    float shift = workgroup_sum(lid < count ? load(x, base + lid) : 0.0) / float(min(count, WG_SIZE));
    STRIDED_SUM(vec2, acc, count, moments(load(x, base + i) - shift));
#endif
    vec2 m = workgroup_sum2(acc) / float(count);  // (E[d], E[d²])
    if (lid == 0) {
        stats[2 * group] = shift + m.x;
        stats[2 * group + 1] = inversesqrt(max(m.y - m.x * m.x, 0.0) + p.eps);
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
