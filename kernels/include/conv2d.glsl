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

// Inputs the kernels read through texel views (one gather a fetch on Mesa 22.3's
// lavapipe, where a lane-varying storage load runs lane by lane) or, in their STORAGE
// variants, through storage buffers (Mesa 25's gallivm gathers those too, and its texel
// fetches go through a function call). TEXELS4 reads four floats an element.
#ifdef STORAGE
#define TEXELS(B, NAME) layout(set = 0, binding = B) readonly buffer NAME##_buffer { float NAME[]; };
#define TEXELS4(B, NAME) layout(set = 0, binding = B) readonly buffer NAME##_buffer { vec4 NAME[]; };
#define FETCH(NAME, I) NAME[I]
#define FETCH4(NAME, I) NAME[I]
#else
#define TEXELS(B, NAME) layout(set = 0, binding = B) uniform textureBuffer NAME;
#define TEXELS4(B, NAME) layout(set = 0, binding = B) uniform textureBuffer NAME;
#define FETCH(NAME, I) texelFetch(NAME, int(I)).x
#define FETCH4(NAME, I) texelFetch(NAME, int(I))
#endif

uint workgroup_index() {
    return gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
}

uint div_up(uint a, uint b) {
    return (a + b - 1) / b;
}
