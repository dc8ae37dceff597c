#version 450
// Backward of the gradient loss L = mean over S of (|Sx(e)| + |Sy(e)|) / 2, S the eroded
// mask, e = pred - target, in two passes over a stack of h x w planes:
//   signs:  signs[2i] = sign(Sx(e)_i) / 2, signs[2i+1] = sign(Sy(e)_i) / 2 on S, else 0
//           (sign(0) = 0)
//   gather: grad[q] = dloss/count * sum over the 3x3 taps (dr, dc) of
//           signs_x[q - (dr,dc)] * Kx[dr][dc] + signs_y[q - (dr,dc)] * Ky[dr][dc]
//           over the taps whose pixel q - (dr,dc) lies in the plane (count = |S|).
//! variant signs: SIGNS
//! variant gather: GATHER
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

#if defined(SIGNS)
layout(set = 0, binding = 0) readonly buffer Pred { float pred[]; };
layout(set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(set = 0, binding = 2) readonly buffer Mask { uint mask[]; };
layout(set = 0, binding = 3) writeonly buffer Signs { float signs[]; };
#else
layout(set = 0, binding = 0) readonly buffer Signs { float signs[]; };
layout(set = 0, binding = 1) readonly buffer Stats { float stats[]; };
layout(set = 0, binding = 2) readonly buffer Dloss { float dloss[]; };
layout(set = 0, binding = 3) writeonly buffer Grad { float grad[]; };
#endif
layout(push_constant) uniform Push { uint n; uint h; uint w; } p;

#if defined(SIGNS)
#include "sobel_loss.glsl"

void main() {
    uint i = linear_index();
    if (i >= p.n) return;
    float sx, sy;
    bool inside = sobel_at(i, sx, sy);
    signs[2 * i] = inside ? 0.5 * sign(sx) : 0.0;
    signs[2 * i + 1] = inside ? 0.5 * sign(sy) : 0.0;
}
#else
void main() {
    uint q = linear_index();
    if (q >= p.n) return;
    if (stats[1] <= 0.0) {
        grad[q] = 0.0;
        return;
    }
    int r = int((q / p.w) % p.h);
    int c = int(q % p.w);
    float g = 0.0;
    for (int dr = -1; dr <= 1; ++dr) {
        for (int dc = -1; dc <= 1; ++dc) {
            int pr = r - dr;
            int pc = c - dc;
            if (pr < 0 || pc < 0 || pr >= int(p.h) || pc >= int(p.w)) continue;
            uint at = uint(int(q) - dr * int(p.w) - dc);
            // Kx = [[-1,0,1],[-2,0,2],[-1,0,1]], Ky its transpose, indexed by the tap.
            float kx = float(dc) * (dr == 0 ? 2.0 : 1.0);
            float ky = float(dr) * (dc == 0 ? 2.0 : 1.0);
            g += signs[2 * at] * kx + signs[2 * at + 1] * ky;
        }
    }
    grad[q] = g * (dloss[0] / stats[1]);
}
#endif
