#version 450
// Dynamic 1x1 filter, gradient of the filters, first pass: the pixels of each pair are
// cut into chunks of p.chunk, and
//   partial[n, c, i, j] = sum over pixels q of chunk c of dy[n,i,q] * in[n,j,q]
// with in = [f; x]. One invocation computes a BLOCK x BLOCK tile of (i, j) for one
// (n, c), adding the chunk's pixels in order; the second pass
// (dynamic_filter_grad_weight_sum) adds the chunks in order, so the result does not
// depend on scheduling. Invocations are linear: tile fastest, then chunk, then n.
#include "common.glsl"
#define BLOCK 4
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer F { float f[]; };
layout(set = 0, binding = 1) readonly buffer X { float x[]; };
layout(set = 0, binding = 2) readonly buffer Dy { float dy[]; };
layout(set = 0, binding = 3) writeonly buffer Partial { float partial[]; };
layout(push_constant) uniform Push { uint n; uint d; uint hw; uint chunk; uint chunks; } p;

void main() {
    uint idx = linear_index();
    uint k = p.d + 4;
    uint ib = (p.d + BLOCK - 1) / BLOCK;
    uint jb = (k + BLOCK - 1) / BLOCK;
    uint tiles = ib * jb;
    if (idx >= p.n * p.chunks * tiles) return;
    uint tile = idx % tiles;
    uint c = (idx / tiles) % p.chunks;
    uint n = idx / (tiles * p.chunks);
    uint i0 = (tile / jb) * BLOCK;
    uint j0 = (tile % jb) * BLOCK;

    // Row and column offsets (clamped to the last valid one; extra results are dropped).
    uint yrow[BLOCK];
    uint icol[BLOCK];
    bool from_f[BLOCK];
    for (uint b = 0; b < BLOCK; ++b) {
        yrow[b] = (n * p.d + min(i0 + b, p.d - 1)) * p.hw;
        uint j = min(j0 + b, k - 1);
        from_f[b] = j < p.d;
        icol[b] = from_f[b] ? (n * p.d + j) * p.hw : (n * 4 + j - p.d) * p.hw;
    }
    float acc[BLOCK][BLOCK];
    for (uint a = 0; a < BLOCK; ++a)
        for (uint b = 0; b < BLOCK; ++b) acc[a][b] = 0.0;
    uint begin = c * p.chunk;
    uint end = min(begin + p.chunk, p.hw);
    for (uint q = begin; q < end; ++q) {
        float g[BLOCK];
        float v[BLOCK];
        for (uint a = 0; a < BLOCK; ++a) g[a] = dy[yrow[a] + q];
        for (uint b = 0; b < BLOCK; ++b) v[b] = from_f[b] ? f[icol[b] + q] : x[icol[b] + q];
        for (uint a = 0; a < BLOCK; ++a)
            for (uint b = 0; b < BLOCK; ++b) acc[a][b] += g[a] * v[b];
    }
    uint base = (n * p.chunks + c) * p.d * k;
    for (uint a = 0; a < BLOCK; ++a) {
        uint i = i0 + a;
        if (i >= p.d) break;
        for (uint b = 0; b < BLOCK; ++b) {
            uint j = j0 + b;
            if (j < k) partial[base + i * k + j] = acc[a][b];
        }
    }
}
