#version 450
// Backward of the element-wise losses, with dloss[0] the upstream gradient of the
// scalar loss and stats = [berHu threshold c, count] from the forward:
//   berhu: grad = dloss/count * (|e| <= c or c = 0 ? sign(e) : e / c) over the mask
//          (e = pred - target, sign(0) = 0; c is a constant: no gradient through it)
//   mean:  grad = dloss/count over the mask
// and 0 outside the mask or when count = 0.
//! variant berhu: BERHU
//! variant mean: MEAN
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

#if defined(BERHU)
layout(set = 0, binding = 0) readonly buffer Pred { float pred[]; };
layout(set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(set = 0, binding = 2) readonly buffer Mask { uint mask[]; };
layout(set = 0, binding = 3) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 4) readonly buffer Dloss { float dloss[]; };
layout(set = 0, binding = 5) writeonly buffer Grad { float grad[]; };
#else
layout(set = 0, binding = 0) readonly buffer Mask { uint mask[]; };
layout(set = 0, binding = 1) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 2) readonly buffer Dloss { float dloss[]; };
layout(set = 0, binding = 3) writeonly buffer Grad { float grad[]; };
#endif
layout(push_constant) uniform Push { uint n; } p;

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    if (mask[i] == 0u || stats[1] <= 0.0) {
        grad[i] = 0.0;
        return;
    }
    float scale = dloss[0] / stats[1];
#if defined(BERHU)
    float e = pred[i] - target[i];
    float c = stats[0];
    grad[i] = scale * ((abs(e) <= c || c <= 0.0) ? sign(e) : e / c);
#else
    grad[i] = scale;
#endif
}
