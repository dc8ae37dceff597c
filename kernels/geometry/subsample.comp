#version 450
// One pyramid level: out[n, c, i, j] = in[n, c, stride·i, stride·j] on raw 32-bit
// words (inverse depth and ids alike), the sub-sampling MODEL.md's scales use.
layout(local_size_x = 64) in;

layout(set = 0, binding = 0) readonly buffer Src { uint src[]; };
layout(set = 0, binding = 1) writeonly buffer Dst { uint dst[]; };
layout(push_constant) uniform Push { uint planes; uint height; uint width; uint out_height; uint out_width; uint stride; } p;

void main() {
    uint out_hw = p.out_height * p.out_width;
    uint pixel = gl_GlobalInvocationID.x;
    uint plane = gl_WorkGroupID.y + gl_WorkGroupID.z * gl_NumWorkGroups.y;
    if (pixel >= out_hw || plane >= p.planes) return;
    uint i = pixel / p.out_width, j = pixel % p.out_width;
    dst[plane * out_hw + pixel] = src[(plane * p.height + p.stride * i) * p.width + p.stride * j];
}
