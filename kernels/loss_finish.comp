#version 450
// Second pass of the losses, one workgroup: combines the `groups` pairs (value, count)
// of loss_partial. Invocation l takes groups l, l + WG_SIZE, ... in order, then the
// workgroup reduces pairwise: the result does not depend on scheduling. Counts are
// added as integers (exact).
//   max:  stats[0] = factor * (largest value)            (the berHu threshold c)
//   mean: loss[0] = sum / count (0 if count = 0), stats[1] = count
//! variant max: MAX
//! variant mean: MEAN
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Partial { float partial[]; };
#if defined(MEAN)
layout(set = 0, binding = 1) writeonly buffer Loss { float loss[]; };
layout(set = 0, binding = 2) writeonly buffer Stats { float stats[]; };
#else
layout(set = 0, binding = 1) writeonly buffer Stats { float stats[]; };
#endif
layout(push_constant) uniform Push { uint groups; float factor; } p;

shared float s_val[WG_SIZE];
shared uint s_cnt[WG_SIZE];

void main() {
    uint lid = gl_LocalInvocationID.x;
    float acc = 0.0;
    uint cnt = 0u;
    for (uint g = lid; g < p.groups; g += WG_SIZE) {
#if defined(MAX)
        acc = max(acc, partial[2 * g]);
#else
        acc += partial[2 * g];
#endif
        cnt += uint(partial[2 * g + 1]);
    }
    s_val[lid] = acc;
    s_cnt[lid] = cnt;
    barrier();
    for (uint stride = WG_SIZE / 2; stride > 0; stride /= 2) {
        if (lid < stride) {
#if defined(MAX)
            s_val[lid] = max(s_val[lid], s_val[lid + stride]);
#else
            s_val[lid] += s_val[lid + stride];
#endif
            s_cnt[lid] += s_cnt[lid + stride];
        }
        barrier();
    }
    if (lid == 0) {
#if defined(MAX)
        stats[0] = p.factor * s_val[0];
#else
        loss[0] = s_cnt[0] > 0u ? s_val[0] / float(s_cnt[0]) : 0.0;
        stats[1] = float(s_cnt[0]);
#endif
    }
}
