#version 450
// The masked softmax over views of softmax_views.comp, for more views than one
// invocation may loop over (the loop limit in common.glsl): the host runs each phase
// over ranges [begin, end) of the views, in order, keeping for each position q the
// state (largest kept score, sum of exps, any view kept) in state[3q .. 3q + 2]:
//   max:   the largest kept score and whether any view is kept so far (`resume`: from
//          the previous range)
//   sum:   the sum of exp(x - top) over the kept views, added in view order as in one
//          loop
//   write: y = exp(x - top) / total where kept, 0 elsewhere
//! variant max: MAX
//! variant sum: SUM
//! variant write: WRITE
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Mask { uint mask[]; };
#if defined(WRITE)
layout(set = 0, binding = 2) readonly buffer State { float state[]; };
layout(set = 0, binding = 3) writeonly buffer Y { float y[]; };
#else
layout(set = 0, binding = 2) buffer State { float state[]; };
#endif
layout(push_constant) uniform Push { uint views; uint m; uint begin; uint end; uint resume; } p;

void main() {
    uint q = linear_index();
    if (q >= p.m) return;
#if defined(MAX)
    bool any_kept = p.resume != 0 && state[3 * q + 2] != 0.0;
    float top = p.resume != 0 ? state[3 * q] : 0.0;
    for (uint v = p.begin; v < p.end; ++v) {
        uint e = v * p.m + q;
        if (mask[e] != 0u) {
            top = any_kept ? max(top, x[e]) : x[e];
            any_kept = true;
        }
    }
    state[3 * q] = top;
    state[3 * q + 2] = any_kept ? 1.0 : 0.0;
#elif defined(SUM)
    float top = state[3 * q];
    float total = p.resume != 0 ? state[3 * q + 1] : 0.0;
    for (uint v = p.begin; v < p.end; ++v) {
        uint e = v * p.m + q;
        if (mask[e] != 0u) total += exp(x[e] - top);
    }
    state[3 * q + 1] = total;
#else
    float top = state[3 * q];
    float total = state[3 * q + 1];
    for (uint v = p.begin; v < p.end; ++v) {
        uint e = v * p.m + q;
        y[e] = mask[e] != 0u ? exp(x[e] - top) / total : 0.0;
    }
#endif
}
