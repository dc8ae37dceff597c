#version 450
// conv2d backward to the weight: dweight[o, ci, ky, kx] = Σ_{b, oy, ox} dy[b, o, oy, ox] ·
// x[b, g·cin_g + ci, oy·STRIDE − padding + ky·dilation, ox·STRIDE − padding + kx·dilation].
// A block of weights is OC_BLOCK output channels of a group × CIS input channels of
// the group × ROWS kernel rows (of KW taps each). SPLIT invocations share a block: each adds every
// SPLIT-th output position, then they reduce pairwise in shared memory. Deterministic,
// no atomics; the rounding error grows like n/SPLIT + log2(SPLIT) for n = N·ho·wo.
#include "conv2d.glsl"
#define OC_BLOCK 4
// Specialization constants: the stride and the kernel width (p.stride and p.kw hold the
// same values), for constant divisions and the register block, the kernel rows per
// block (a divisor of kh), the invocations per block (a power of two, at most CONV_WG)
// and the input channels per block; the host picks the last three.
layout(constant_id = 0) const uint STRIDE = 1;
layout(constant_id = 1) const uint KW = 3;
layout(constant_id = 2) const uint ROWS = 1;
layout(constant_id = 3) const uint SPLIT = CONV_WG;
layout(constant_id = 4) const uint CIS = 1;
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) readonly buffer X { float x[]; };
layout(set = 0, binding = 1) readonly buffer DY { float dy[]; };
layout(set = 0, binding = 2) writeonly buffer DW { float dweight[]; };

shared float partial[OC_BLOCK * CIS * ROWS * KW][CONV_WG];

void main() {
    uint lid = gl_LocalInvocationID.x;
    // A variable, not the constant: expressions of specialization constants would
    // become OpSpecConstantOp, which the build's reflection does not evaluate.
    uint split = SPLIT;
    uint part = lid % split;
    uint cblocks = div_up(p.cout_g, OC_BLOCK);
    uint rows = ROWS, cis = CIS;
    uint chunks = p.kh / rows;
    uint ciblocks = div_up(p.cin_g, cis);
    uint blocks = p.groups * cblocks * ciblocks * chunks;
    uint first = workgroup_index() * (CONV_WG / split);
    // Groups past the end (the 2-D grid rounds up) leave together: barrier() stays uniform.
    if (first >= blocks) return;
    uint i = first + lid / split;
    bool in_range = i < blocks;
    i = min(i, blocks - 1);
    uint ky0 = i % chunks * rows; i /= chunks;
    uint ci0 = i % ciblocks * cis; i /= ciblocks;
    uint cb = i % cblocks;
    uint g = i / cblocks;

    uint o0 = g * p.cout_g + cb * OC_BLOCK;
    uint nc = min(uint(OC_BLOCK), p.cout_g - cb * OC_BLOCK);
    uint nci = min(cis, p.cin_g - ci0);
    uint cx0 = g * p.cin_g + ci0;                        // first input channel
    uint hw = p.ho * p.wo;
    int iy_off = int(ky0 * p.dilation) - int(p.padding);

    // acc[((c · CIS + j) · ROWS + r) · KW + kx] is the weight (o0 + c, ci0 + j, ky0 + r, kx).
    float acc[OC_BLOCK * CIS * ROWS * KW];
    for (uint j = 0; j < OC_BLOCK * CIS * ROWS * KW; ++j) acc[j] = 0.0;
    // Output position (b, oy, ox) = part, part + split, ...: advanced without divisions.
    uint step_y = split / p.wo, step_x = split % p.wo;
    uint b = part / hw, oy = part % hw / p.wo, ox = part % p.wo;
    while (b < p.n) {
        uint d = ((b * p.c_out + o0) * p.ho + oy) * p.wo + ox;
        float dv[OC_BLOCK];
        for (uint c = 0; c < OC_BLOCK; ++c) dv[c] = c < nc ? dy[d + c * hw] : 0.0;
        int ix0 = int(ox * STRIDE) - int(p.padding);
        for (uint j = 0; j < CIS; ++j) {
            // Channels past the group's end read channel cx0 (valid) and are not stored.
            uint xplane = (b * p.c_in + cx0 + (j < nci ? j : 0)) * p.h;
            for (uint r = 0; r < ROWS; ++r) {
                int iy = int(oy * STRIDE) + iy_off + int(r * p.dilation);
                if (iy < 0 || iy >= int(p.h)) continue;
                uint xrow = (xplane + uint(iy)) * p.w;
                for (uint kx = 0; kx < KW; ++kx) {
                    int ix = ix0 + int(kx * p.dilation);
                    float xv = (ix >= 0 && ix < int(p.w)) ? x[xrow + uint(ix)] : 0.0;
                    for (uint c = 0; c < OC_BLOCK; ++c) acc[((c * CIS + j) * ROWS + r) * KW + kx] += dv[c] * xv;
                }
            }
        }
        ox += step_x;
        oy += step_y;
        if (ox >= p.wo) { ox -= p.wo; oy += 1; }
        while (oy >= p.ho) { oy -= p.ho; b += 1; }
    }
    if (split > 1) {
        for (uint j = 0; j < OC_BLOCK * CIS * ROWS * KW; ++j) partial[j][lid] = acc[j];
        barrier();
        for (uint s = split / 2; s > 0; s /= 2) {
            if (part < s)
                for (uint j = 0; j < OC_BLOCK * CIS * ROWS * KW; ++j) partial[j][lid] += partial[j][lid + s];
            barrier();
        }
        for (uint j = 0; j < OC_BLOCK * CIS * ROWS * KW; ++j) acc[j] = partial[j][lid];
    }
    if (in_range && part == 0)
        for (uint c = 0; c < nc; ++c)
            for (uint j = 0; j < nci; ++j)
                for (uint r = 0; r < ROWS; ++r)
                    for (uint kx = 0; kx < KW; ++kx)
                        dweight[(((o0 + c) * p.cin_g + ci0 + j) * p.kh + ky0 + r) * KW + kx] =
                            acc[((c * CIS + j) * ROWS + r) * KW + kx];
}
