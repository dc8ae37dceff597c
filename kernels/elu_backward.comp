#version 450
// ELU backward from the saved input: dx = dy for x > 0, dy * alpha * exp(x) otherwise.
// ADD_REPEATED: the input x = a + b (b repeated along a, as in elu.comp) is summed again.
//! variant plain:
//! variant add_repeated: ADD_REPEATED
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
#ifdef ADD_REPEATED
layout(set = 0, binding = 1) readonly buffer B { float b[]; };
layout(set = 0, binding = 2) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 3) writeonly buffer Dx { float dx[]; };
#else
layout(set = 0, binding = 1) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer Dx { float dx[]; };
#endif
layout(push_constant) uniform Push { uint n; float alpha; } p;

void main() {
#ifdef ADD_REPEATED
    uint j = plane_element();
    if (j >= p.n) return;
    uint i = plane_index() * p.n + j;
    float v = x[i] + b[j];
#else
    uint i = linear_index();
    if (i >= p.n) return;
    float v = x[i];
#endif
    dx[i] = v > 0.0 ? dy[i] : dy[i] * p.alpha * exp(v);
}
