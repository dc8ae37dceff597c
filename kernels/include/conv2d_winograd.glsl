// Shared by the Winograd F(2×2, 3×3) kernels (src/ops/conv2d_winograd.rs): a stride-1
// 3×3 conv as 16 matrix products, one per position ξ = 4i + j of a 4×4 input tile,
//   y tile (2×2) = Aᵀ [ (G w Gᵀ) ⊙ (Bᵀ d B) ] A,
// summed over input channels in the transformed domain (the product is a grouped 1×1
// conv, conv2d_1x1.comp). Layouts, for a chunk of `images` images starting at `n0`:
//   V [image][ξ][C_in][tiles_padded]   transformed input tiles
//   U [ξ][C_out][C_in/groups]          transformed weights (the 1×1 conv's weight)
//   M [image][ξ][C_out][tiles_padded]  their products
// Tile t = ty·tiles_w + tx covers output rows 2ty, 2ty + 1 and columns 2tx, 2tx + 1;
// tiles_padded rounds the tile count up to a multiple of 4 (the 1×1 kernel reads quads).
#include "common.glsl"

layout(push_constant) uniform Push {
    uint n0; uint images; uint c_in; uint h;
    uint w; uint padding; uint c_out; uint ho;
    uint wo; uint tiles_w; uint tiles; uint tiles_padded;
    uint cin_g; uint cout_g;
} p;
