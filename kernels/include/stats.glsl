// Workgroup sums for the normalisation kernels (group norm, per-view input
// normalisation). A workgroup of WG_SIZE invocations sums `count` values: each
// invocation adds its strided values in blocks of SUM_BLOCK (a block's partial sum is
// then added to the invocation's total), then the workgroup adds the totals pairwise
// in shared memory. A sum of M values thus goes through at most
// SUM_BLOCK + ceil(M / (WG_SIZE * SUM_BLOCK)) + log2(WG_SIZE) roundings, which keeps
// the error small for long groups (see Tolerance::NORM).
#include "common.glsl"
#define SUM_BLOCK 32

// acc (of type T) = this invocation's share of the sum over i in [0, count) of VALUE,
// an expression of `i`.
#define STRIDED_SUM(T, acc, count, VALUE)                                              \
    {                                                                                  \
        acc = T(0.0);                                                                  \
        for (uint block_ = gl_LocalInvocationID.x; block_ < (count); block_ += WG_SIZE * SUM_BLOCK) { \
            T part_ = T(0.0);                                                          \
            for (uint k_ = 0; k_ < SUM_BLOCK; ++k_) {                                  \
                uint i = block_ + k_ * WG_SIZE;                                        \
                if (i < (count)) part_ += (VALUE);                                     \
            }                                                                          \
            acc += part_;                                                              \
        }                                                                              \
    }

shared vec2 wg_partial[WG_SIZE];

// The sum of `v` over the workgroup, returned to every invocation. Call it in uniform
// control flow; consecutive calls are safe (the leading barrier protects the reuse).
vec2 workgroup_sum2(vec2 v) {
    uint lid = gl_LocalInvocationID.x;
    barrier();
    wg_partial[lid] = v;
    barrier();
    for (uint stride = WG_SIZE / 2; stride > 0; stride /= 2) {
        if (lid < stride) wg_partial[lid] += wg_partial[lid + stride];
        barrier();
    }
    return wg_partial[0];
}

float workgroup_sum(float v) {
    return workgroup_sum2(vec2(v, 0.0)).x;
}

// The index of this workgroup in the 2-D grid of ops::grid.
uint workgroup_index() {
    return gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
}
