#version 450
// conv2d backward to the input, as a gather (no atomics): dx[b, g·cin_g + ci, iy, ix] =
// Σ_{o in group g, ky, kx} weight[o, ci, ky, kx] · dy[b, o, oy, ox] over the taps where
// iy = oy·stride − padding + ky·dilation (and likewise ix) for an output pixel (oy, ox)
// inside the output. Each invocation computes CH_BLOCK input channels of one group ×
// PX_BLOCK consecutive pixels of one input row.
#include "conv2d.glsl"
// The stride as a specialization constant (p.stride holds the same value): the
// divisions by it below are by a constant.
layout(constant_id = 0) const uint STRIDE = 1;
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) readonly buffer DY { float dy[]; };
layout(set = 0, binding = 1) readonly buffer Wt { float weight[]; };
layout(set = 0, binding = 2) writeonly buffer DX { float dx[]; };

// The output coordinate that input coordinate `i` reaches through tap `k`, or -1.
int output_coord(int i, uint k, uint size) {
    int t = i + int(p.padding) - int(k * p.dilation);
    if (t < 0 || uint(t) % STRIDE != 0) return -1;
    int o = int(uint(t) / STRIDE);
    return o < int(size) ? o : -1;
}

void main() {
    uint i = workgroup_index() * CONV_WG + gl_LocalInvocationID.x;
    uint wblocks = div_up(p.w, PX_BLOCK);
    uint cblocks = div_up(p.cin_g, CH_BLOCK);
    if (i >= p.n * p.groups * cblocks * p.h * wblocks) return;
    uint iwb = i % wblocks; i /= wblocks;
    uint iy = i % p.h; i /= p.h;
    uint cb = i % cblocks; i /= cblocks;
    uint g = i % p.groups;
    uint b = i / p.groups;

    uint c0 = cb * CH_BLOCK;                             // first input channel within the group
    uint nc = min(uint(CH_BLOCK), p.cin_g - c0);
    uint ix0 = iwb * PX_BLOCK;
    uint taps = p.kh * p.kw;

    float acc[CH_BLOCK][PX_BLOCK];
    for (uint c = 0; c < CH_BLOCK; ++c)
        for (uint q = 0; q < PX_BLOCK; ++q) acc[c][q] = 0.0;

    for (uint oc = 0; oc < p.cout_g; ++oc) {
        uint o = g * p.cout_g + oc;
        uint dyplane = (b * p.c_out + o) * p.ho;
        uint wbase = (o * p.cin_g + c0) * taps;
        for (uint ky = 0; ky < p.kh; ++ky) {
            int oy = output_coord(int(iy), ky, p.ho);
            if (oy < 0) continue;
            uint dyrow = (dyplane + uint(oy)) * p.wo;
            for (uint kx = 0; kx < p.kw; ++kx) {
                float wv[CH_BLOCK];
                for (uint c = 0; c < CH_BLOCK; ++c)
                    wv[c] = c < nc ? weight[wbase + c * taps + ky * p.kw + kx] : 0.0;
                for (uint q = 0; q < PX_BLOCK; ++q) {
                    int ox = ix0 + q < p.w ? output_coord(int(ix0 + q), kx, p.wo) : -1;
                    float dv = ox >= 0 ? dy[dyrow + uint(ox)] : 0.0;
                    for (uint c = 0; c < CH_BLOCK; ++c) acc[c][q] += wv[c] * dv;
                }
            }
        }
    }

    for (uint c = 0; c < nc; ++c) {
        uint dxrow = ((b * p.c_in + g * p.cin_g + c0 + c) * p.h + iy) * p.w;
        for (uint q = 0; q < PX_BLOCK; ++q)
            if (ix0 + q < p.w) dx[dxrow + ix0 + q] = acc[c][q];
    }
}
