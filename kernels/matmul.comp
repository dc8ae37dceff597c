#version 450
// Batched matrix product with arbitrary strides, the kernel of linear layers and their
// backward: for batch z (the grid's z axis), C[z] = A[z] · B[z] (+ bias[j] per column
// with BIAS), where
//   A[z](i, k) = a[z*a_batch + i*a_row + k*a_col]   (M × K)
//   B[z](k, j) = b[z*b_batch + k*b_row + j*b_col]   (K × N)
//   C[z](i, j) = c[(z*M + i)*N + j]                  (M × N, row-major)
// so that transposed operands (x·Wᵀ, dyᵀ·x) are strides, not copies. A workgroup of
// 16×16 invocations computes a (16·TM)×64 tile of C, each invocation a TM×4 register
// block, over K in tiles of 16 staged in shared memory. The products of one K-tile are
// summed into a partial sum first, then added to the total (see Tolerance::MATMUL).
// The `_m32` variants (TM = 2) serve products of at most 32 rows. One dispatch covers
// the K-tiles in [k_begin, k_end); with `resume` it starts from the partial sums that
// the previous range stored in C, so that a long K split into ranges on the host (the
// loop limit in common.glsl) adds the same values in the same order as one range.
//! variant plain: TM=4
//! variant bias: TM=4 BIAS
//! variant plain_m32: TM=2
//! variant bias_m32: TM=2 BIAS
#extension GL_EXT_control_flow_attributes : require
#define TILE_M (THREADS * TM)
#define TILE 64
#define KTILE 16
#define THREADS 16
layout(local_size_x = THREADS, local_size_y = THREADS) in;

layout(set = 0, binding = 0) readonly buffer A { float a[]; };
layout(set = 0, binding = 1) readonly buffer B { float b[]; };
#if defined(BIAS)
layout(set = 0, binding = 2) readonly buffer Bias { float bias[]; };
layout(set = 0, binding = 3) buffer C { float c[]; };
#else
layout(set = 0, binding = 2) buffer C { float c[]; };
#endif
layout(push_constant) uniform Push {
    uint m;
    uint n;
    uint k;
    uint a_batch;
    uint a_row;
    uint a_col;
    uint b_batch;
    uint b_row;
    uint b_col;
    uint k_begin;  // a multiple of KTILE
    uint k_end;
    uint resume;
} p;

shared float a_tile[KTILE][TILE_M];  // a_tile[kk][row]
shared float b_tile[KTILE][TILE];  // b_tile[kk][column]

void main() {
    uint tx = gl_LocalInvocationID.x;
    uint ty = gl_LocalInvocationID.y;
    uint lid = ty * THREADS + tx;
    uint row0 = gl_WorkGroupID.y * TILE_M;
    uint col0 = gl_WorkGroupID.x * TILE;
    uint z = gl_WorkGroupID.z;
    uint a_base = z * p.a_batch;
    uint b_base = z * p.b_batch;

    float acc[TM][4];
    [[unroll]] for (uint r = 0; r < TM; ++r) {
        uint row = row0 + ty + THREADS * r;
        [[unroll]] for (uint s = 0; s < 4; ++s) {
            uint col = col0 + tx + THREADS * s;
            acc[r][s] = (p.resume != 0 && row < p.m && col < p.n) ? c[(z * p.m + row) * p.n + col] : 0.0;
        }
    }

    for (uint k0 = p.k_begin; k0 < p.k_end; k0 += KTILE) {
        // Stage A's TILE_M×16 and B's 16×64 tiles (zeros outside the matrices).
        for (uint e = lid; e < KTILE * TILE_M; e += THREADS * THREADS) {
            uint kk = e % KTILE;
            uint row = e / KTILE;
            uint gk = k0 + kk;
            uint gr = row0 + row;
            a_tile[kk][row] = (gr < p.m && gk < p.k) ? a[a_base + gr * p.a_row + gk * p.a_col] : 0.0;
        }
        for (uint e = lid; e < KTILE * TILE; e += THREADS * THREADS) {
            uint col = e % TILE;
            uint kb = e / TILE;
            uint gc = col0 + col;
            uint gkb = k0 + kb;
            b_tile[kb][col] = (gc < p.n && gkb < p.k) ? b[b_base + gkb * p.b_row + gc * p.b_col] : 0.0;
        }
        barrier();
        float part[TM][4];
        [[unroll]] for (uint r = 0; r < TM; ++r)
            [[unroll]] for (uint s = 0; s < 4; ++s) part[r][s] = 0.0;
        [[unroll]] for (uint kk = 0; kk < KTILE; ++kk) {
            float av[TM];
            float bv[4];
            [[unroll]] for (uint r = 0; r < TM; ++r) av[r] = a_tile[kk][ty + THREADS * r];
            [[unroll]] for (uint s = 0; s < 4; ++s) bv[s] = b_tile[kk][tx + THREADS * s];
            [[unroll]] for (uint r = 0; r < TM; ++r)
                [[unroll]] for (uint s = 0; s < 4; ++s) part[r][s] += av[r] * bv[s];
        }
        [[unroll]] for (uint r = 0; r < TM; ++r)
            [[unroll]] for (uint s = 0; s < 4; ++s) acc[r][s] += part[r][s];
        barrier();
    }

    [[unroll]] for (uint r = 0; r < TM; ++r) {
        uint row = row0 + ty + THREADS * r;
        if (row >= p.m) continue;
        [[unroll]] for (uint s = 0; s < 4; ++s) {
            uint col = col0 + tx + THREADS * s;
            if (col >= p.n) continue;
#if defined(BIAS)
            c[(z * p.m + row) * p.n + col] = acc[r][s] + bias[col];
#else
            c[(z * p.m + row) * p.n + col] = acc[r][s];
#endif
        }
    }
}
