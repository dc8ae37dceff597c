#version 450
// out[i] = a[i] OP b[i] for i < n.
//! variant add: OP_ADD
//! variant mul: OP_MUL
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer A { float a[]; };
layout(set = 0, binding = 1) readonly buffer B { float b[]; };
layout(set = 0, binding = 2) writeonly buffer Out { float out_[]; };
layout(push_constant) uniform Push { uint n; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
#if defined(OP_ADD)
    out_[i] = a[i] + b[i];
#elif defined(OP_MUL)
    out_[i] = a[i] * b[i];
#else
#error "binary.comp needs OP_ADD or OP_MUL"
#endif
}
