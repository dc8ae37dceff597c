#version 450
// ELU: y = x for x > 0, alpha * (exp(x) - 1) otherwise.
// ADD_REPEATED: of x = a + b with b repeated along a (the attention scorer's candidate
// half plus its target half): b holds n elements, plane k of a (ops::planewise) adds it.
//! variant plain:
//! variant add_repeated: ADD_REPEATED
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
#ifdef ADD_REPEATED
layout(set = 0, binding = 1) readonly buffer B { float b[]; };
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
#else
layout(set = 0, binding = 1) writeonly buffer Y { float y[]; };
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
    y[i] = v > 0.0 ? v : p.alpha * (exp(v) - 1.0);
}
