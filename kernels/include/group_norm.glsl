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
} p;
