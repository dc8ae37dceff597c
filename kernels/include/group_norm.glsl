// Push constants shared by the group-norm kernels (GroupNormPush in src/ops/group_norm.rs).
// Groups are contiguous blocks of `group_channels` channels; stats[(n*groups+g)*2 + 0/1]
// hold the group's mean and 1/sqrt(var + eps).
layout(push_constant) uniform Push {
    uint total;           // N*C*H*W
    uint hw;              // H*W
    uint channels;        // C
    uint group_channels;  // C / groups
    uint groups;
    uint views;           // N
    float eps;
    // backward finish only: the views (dgamma, dbeta) and a group's channels (A, B)
    // in [range_begin, range_end) are added, with `resume` to the previous range's sums
    // (ab holds them undivided until the `last` range): the loop limit, common.glsl.
    uint range_begin, range_end, resume, last;
    uint width;           // W (norm_elu's shuffled variants: the output's)
} p;
