// Shared helpers for element-wise kernels.
//
// Element-wise kernels run WG_SIZE invocations per workgroup on a 2-D grid of
// workgroups, because one dimension of the grid is limited to 65535 groups on most
// devices (and 65535 * 256 elements is less than a 128 MiB buffer holds).
#define WG_SIZE 256

// Loop limit: llvmpipe (lavapipe) silently ends every loop of an invocation once the
// invocation has run 65535 loop iterations in all, over all its loops
// (LP_MAX_TGSI_LOOP_ITERATIONS; a loop of n trips costs n + 1, loops of a constant trip
// count are unrolled and cost nothing). Results are just truncated, so hosts must bound
// each invocation's loops (ops::LOOP_ITERATIONS_MAX): split long loops into ranges,
// blocks or more invocations, or refuse the shape.

uint linear_index() {
    return (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * WG_SIZE + gl_LocalInvocationID.x;
}

// A planewise dispatch (ops::planewise): the plane of this workgroup (uniform: what
// depends on it only is computed once per workgroup) and the element within it.
uint plane_index() {
    return gl_WorkGroupID.z * gl_NumWorkGroups.y + gl_WorkGroupID.y;
}
uint plane_element() {
    return gl_WorkGroupID.x * WG_SIZE + gl_LocalInvocationID.x;
}
