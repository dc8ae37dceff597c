// Shared by the Winograd F(TILE×TILE, 3×3) kernels (src/ops/conv2d_winograd.rs): a
// stride-1 3×3 conv as WIN² matrix products (WIN = TILE + 2), one per position
// ξ = WIN·i + j of a WIN×WIN input tile,
//   y tile (TILE×TILE) = Aᵀ [ (G w Gᵀ) ⊙ (Bᵀ d B) ] A,
// summed over input channels in the transformed domain (the product is a grouped 1×1
// conv, conv2d_1x1.comp). TILE is 2 or 4 (Lavin & Gray's matrices). Layouts, for a
// chunk of `images` images starting at `n0`:
//   V [image][ξ][C_in][tiles_padded]   transformed input tiles
//   U [ξ][C_out][C_in/groups]          transformed weights (the 1×1 conv's weight)
//   M [image][ξ][C_out][tiles_padded]  their products
// Tile t = ty·tiles_w + tx covers output rows TILE·ty .. TILE·ty + TILE − 1 and the same
// columns from TILE·tx; tiles_padded rounds the tile count up to a multiple of 4 (the
// 1×1 kernel reads quads). Kernels unroll by macros over named vec4 values (four tiles,
// or four weights, a vec4), no arrays: llvmpipe keeps an array indexed in a loop in
// memory. Reads are texel fetches (on lavapipe one gather; a storage-buffer load is a
// loop over the lanes).
#include "common.glsl"
#define WIN (TILE + 2)
#define POSITIONS (WIN * WIN)

layout(push_constant) uniform Push {
    uint n0; uint images; uint c_in; uint h;
    uint w; uint padding; uint c_out; uint ho;
    uint wo; uint tiles_w; uint tiles; uint tiles_padded;
    uint cin_g; uint cout_g;
} p;

// Repeat M(i) over the WIN (or TILE) indices i; the ALL_ forms take a second argument,
// M(A, i), for use inside a FOR_ (a macro does not expand inside its own expansion).
#if TILE == 2
#define FOR_WIN(M) M(0) M(1) M(2) M(3)
#define FOR_TILE(M) M(0) M(1)
#define ALL_WIN(M, A) M(A, 0) M(A, 1) M(A, 2) M(A, 3)
#define ALL_TILE(M, A) M(A, 0) M(A, 1)
#elif TILE == 4
#define FOR_WIN(M) M(0) M(1) M(2) M(3) M(4) M(5)
#define FOR_TILE(M) M(0) M(1) M(2) M(3)
#define ALL_WIN(M, A) M(A, 0) M(A, 1) M(A, 2) M(A, 3) M(A, 4) M(A, 5)
#define ALL_TILE(M, A) M(A, 0) M(A, 1) M(A, 2) M(A, 3)
#else
#error TILE must be 2 or 4
#endif

// The transforms are written once for a vector of values `name<row><column>` and
// applied down column x (COL_AT) or along row x (ROW_AT): element k of it.
#define COL_AT(name, k, x) name##k##x
#define ROW_AT(name, k, x) name##x##k
