#version 450
// Group norm backward, with xhat = (x - mean) * rstd from the forward's stats and
// M = (C/groups)*H*W values per group:
//   dbeta[c]  = sum over n, hw of dy
//   dgamma[c] = sum over n, hw of dy * xhat
//   dx        = rstd * (gamma[c]*dy - A - xhat * B),
//               A = mean over the group of gamma*dy, B = mean of gamma*dy*xhat.
// Three passes, all deterministic (no atomics):
//   reduce: one workgroup per (n, c): sums[n,c] = (sum dy, sum dy*xhat) over H*W;
//           reduce_serial (for small H*W, where a workgroup per channel would mostly
//           wait at barriers): one invocation per (n, c), in blocks of SUM_BLOCK.
//   finish: invocation c < C: dbeta[c], dgamma[c] (sums over n);
//           invocation C + (n*groups + g): ab[n,g] = (A, B) (sums over the group's channels).
//   apply:  dx, one invocation per element.
//! variant reduce: REDUCE
//! variant reduce_serial: REDUCE SERIAL
//! variant finish: FINISH
//! variant apply: APPLY
#include "stats.glsl"
layout(local_size_x = WG_SIZE) in;
#include "group_norm.glsl"

#if defined(REDUCE)
layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 3) writeonly buffer Sums { vec2 sums[]; };
#elif defined(FINISH)
layout(set = 0, binding = 0) readonly buffer Sums { vec2 sums[]; };
layout(set = 0, binding = 1) readonly buffer Gamma { float gamma[]; };
layout(set = 0, binding = 2) buffer Dgamma { float dgamma[]; };
layout(set = 0, binding = 3) buffer Dbeta { float dbeta[]; };
layout(set = 0, binding = 4) buffer Ab { vec2 ab[]; };
#elif defined(APPLY)
layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 3) readonly buffer Gamma { float gamma[]; };
layout(set = 0, binding = 4) readonly buffer Ab { vec2 ab[]; };
layout(set = 0, binding = 5) writeonly buffer Dx { float dx[]; };
#else
#error "group_norm_backward.comp needs REDUCE, FINISH or APPLY"
#endif

void main() {
#if defined(REDUCE)
#if defined(SERIAL)
    uint nc = linear_index();
#else
    uint nc = workgroup_index();
#endif
    if (nc >= p.views * p.channels) return;
    uint group = (nc / p.channels) * p.groups + (nc % p.channels) / p.group_channels;
    float mean = stats[2 * group];
    float rstd = stats[2 * group + 1];
    uint base = nc * p.hw;
#define TERMS(i) vec2(dy[base + i], dy[base + i] * ((x[base + i] - mean) * rstd))
#if defined(SERIAL)
    vec2 total = vec2(0.0);
    for (uint b0 = 0; b0 < p.hw; b0 += SUM_BLOCK) {
        vec2 part = vec2(0.0);
        for (uint i = b0; i < min(b0 + SUM_BLOCK, p.hw); ++i) part += TERMS(i);
        total += part;
    }
    sums[nc] = total;
#else
    vec2 acc;
    STRIDED_SUM(vec2, acc, p.hw, TERMS(i));
    vec2 total = workgroup_sum2(acc);
    if (gl_LocalInvocationID.x == 0) sums[nc] = total;
#endif
#elif defined(FINISH)
    uint t = linear_index();
    if (t < p.channels) {
        vec2 acc = p.resume != 0 ? vec2(dbeta[t], dgamma[t]) : vec2(0.0);
        for (uint n = p.range_begin; n < min(p.range_end, p.views); ++n) acc += sums[n * p.channels + t];
        dbeta[t] = acc.x;
        dgamma[t] = acc.y;
    } else if (t < p.channels + p.views * p.groups) {
        uint group = t - p.channels;
        uint c0 = (group % p.groups) * p.group_channels;
        uint row = (group / p.groups) * p.channels;
        vec2 acc = p.resume != 0 ? ab[group] : vec2(0.0);
        for (uint k = p.range_begin; k < min(p.range_end, p.group_channels); ++k) acc += gamma[c0 + k] * sums[row + c0 + k];
        ab[group] = p.last != 0 ? acc / float(p.group_channels * p.hw) : acc;
    }
#else
    uint i = linear_index();
    if (i >= p.total) return;
    uint nc = i / p.hw;
    uint n = nc / p.channels;
    uint c = nc - n * p.channels;
    uint group = n * p.groups + c / p.group_channels;
    float rstd = stats[2 * group + 1];
    float xhat = (x[i] - stats[2 * group]) * rstd;
    vec2 s = ab[group];
    dx[i] = rstd * (gamma[c] * dy[i] - s.x - xhat * s.y);
#endif
}
