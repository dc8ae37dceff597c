// Shared helpers for element-wise kernels.
//
// Element-wise kernels run WG_SIZE invocations per workgroup on a 2-D grid of
// workgroups, because one dimension of the grid is limited to 65535 groups on most
// devices (and 65535 * 256 elements is less than a 128 MiB buffer holds).
#define WG_SIZE 256

uint linear_index() {
    return (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * WG_SIZE + gl_LocalInvocationID.x;
}
