#version 450
// One Adam step with bias correction (MODEL.md: β1 0.9, β2 0.999, ε 1e-8), on a
// gradient scaled by the device-side clipping factor factor[1] (see clip_factor.comp):
//   g = grad · factor;  m = β1 m + (1−β1) g;  v = β2 v + (1−β2) g²
//   param −= lr · (m / (1−β1^t)) / (sqrt(v / (1−β2^t)) + ε)
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) buffer Param { float param[]; };
layout(set = 0, binding = 1) readonly buffer Grad { float grad[]; };
layout(set = 0, binding = 2) buffer M { float m[]; };
layout(set = 0, binding = 3) buffer V { float v[]; };
layout(set = 0, binding = 4) readonly buffer Factor { float factor[]; };
layout(push_constant) uniform Push {
    uint n;
    float lr;
    float beta1;
    float beta2;
    float eps;
    float bias_correction1;  // 1 − β1^t
    float bias_correction2;  // 1 − β2^t
} p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float g = grad[i] * factor[1];
    float mi = p.beta1 * m[i] + (1.0 - p.beta1) * g;
    float vi = p.beta2 * v[i] + (1.0 - p.beta2) * g * g;
    m[i] = mi;
    v[i] = vi;
    float m_hat = mi / p.bias_correction1;
    float v_hat = vi / p.bias_correction2;
    param[i] = param[i] - p.lr * m_hat / (sqrt(v_hat) + p.eps);
}
