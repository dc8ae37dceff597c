// Shared by the conv2d kernels: NCHW f32 tensors, weight [C_out, C_in/groups, kh, kw]
// (PyTorch semantics), output size ho = (h + 2·padding − dilation·(kh − 1) − 1)/stride + 1.
// Every conv2d kernel takes the same push constants (src/ops/conv2d.rs, `ConvPush`)
// and runs CONV_WG invocations per workgroup on a 2-D grid of workgroups.
#define CONV_WG 64
// Output (or input) channels and pixels of a row that one invocation computes.
#define CH_BLOCK 8
#define PX_BLOCK 8

layout(push_constant) uniform Push {
    uint n; uint c_in; uint h; uint w;
    uint c_out; uint ho; uint wo; uint kh;
    uint kw; uint stride; uint padding; uint dilation;
    uint cin_g; uint cout_g; uint groups; uint chunks;   // chunks: conv2d_grad_weight_sg.comp's
} p;

uint workgroup_index() {
    return gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
}

uint div_up(uint a, uint b) {
    return (a + b - 1) / b;
}
