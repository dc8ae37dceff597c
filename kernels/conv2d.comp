#version 450
// conv2d forward: y[b, o, oy, ox] = bias[o] + Σ_{ci, ky, kx} weight[o, ci, ky, kx] ·
// x[b, g·cin_g + ci, oy·stride − padding + ky·dilation, ox·stride − padding + kx·dilation]
// (g = o / cout_g, zero outside the image). Each invocation computes CH_BLOCK output
// channels of one group × PX_BLOCK consecutive pixels of one output row, so that each
// loaded weight is used PX_BLOCK times and each loaded input value CH_BLOCK times.
//! variant bias: HAS_BIAS
//! variant nobias:
#include "conv2d.glsl"
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer Wt { float weight[]; };
layout(set = 0, binding = 2) writeonly buffer Y { float y[]; };
#ifdef HAS_BIAS
layout(set = 0, binding = 3) readonly buffer B { float bias[]; };
#endif

void main() {
    uint i = workgroup_index() * CONV_WG + gl_LocalInvocationID.x;
    uint wblocks = div_up(p.wo, PX_BLOCK);
    uint cblocks = div_up(p.cout_g, CH_BLOCK);
    if (i >= p.n * p.groups * cblocks * p.ho * wblocks) return;
    uint owb = i % wblocks; i /= wblocks;
    uint oy = i % p.ho; i /= p.ho;
    uint cb = i % cblocks; i /= cblocks;
    uint g = i % p.groups;
    uint b = i / p.groups;

    uint o0 = g * p.cout_g + cb * CH_BLOCK;            // first output channel
    uint nc = min(uint(CH_BLOCK), p.cout_g - cb * CH_BLOCK);
    uint ox0 = owb * PX_BLOCK;
    uint taps = p.kh * p.kw;
    uint wstride = p.cin_g * taps;                      // weight elements per output channel
    int iy0 = int(oy * p.stride) - int(p.padding);
    int ix0 = int(ox0 * p.stride) - int(p.padding);

    float acc[CH_BLOCK][PX_BLOCK];
    for (uint c = 0; c < CH_BLOCK; ++c)
        for (uint q = 0; q < PX_BLOCK; ++q) acc[c][q] = 0.0;

    for (uint ci = 0; ci < p.cin_g; ++ci) {
        uint xplane = (b * p.c_in + g * p.cin_g + ci) * p.h;
        uint wbase = (o0 * p.cin_g + ci) * taps;
        for (uint ky = 0; ky < p.kh; ++ky) {
            int iy = iy0 + int(ky * p.dilation);
            if (iy < 0 || iy >= int(p.h)) continue;
            uint xrow = (xplane + uint(iy)) * p.w;
            for (uint kx = 0; kx < p.kw; ++kx) {
                float wv[CH_BLOCK];
                for (uint c = 0; c < CH_BLOCK; ++c)
                    wv[c] = c < nc ? weight[wbase + c * wstride + ky * p.kw + kx] : 0.0;
                for (uint q = 0; q < PX_BLOCK; ++q) {
                    int ix = ix0 + int(q * p.stride + kx * p.dilation);
                    float xv = (ix >= 0 && ix < int(p.w) && ox0 + q < p.wo) ? x[xrow + uint(ix)] : 0.0;
                    for (uint c = 0; c < CH_BLOCK; ++c) acc[c][q] += wv[c] * xv;
                }
            }
        }
    }

    for (uint c = 0; c < nc; ++c) {
#ifdef HAS_BIAS
        float add = bias[o0 + c];
#else
        float add = 0.0;
#endif
        uint yrow = ((b * p.c_out + o0 + c) * p.ho + oy) * p.wo;
        for (uint q = 0; q < PX_BLOCK; ++q)
            if (ox0 + q < p.wo) y[yrow + ox0 + q] = acc[c][q] + add;
    }
}
