// Pairwise sum of one value per invocation over a workgroup of WG_SIZE invocations,
// through shared memory. Every invocation must call it (it has barriers); the result
// is valid in invocation 0. Pairwise order keeps the rounding error growing like
// log2(WG_SIZE).
shared float workgroup_sum_partial[WG_SIZE];

float workgroup_sum(float value) {
    uint lid = gl_LocalInvocationID.x;
    workgroup_sum_partial[lid] = value;
    barrier();
    for (uint stride = WG_SIZE / 2; stride > 0; stride /= 2) {
        if (lid < stride) workgroup_sum_partial[lid] += workgroup_sum_partial[lid + stride];
        barrier();
    }
    return workgroup_sum_partial[0];
}
