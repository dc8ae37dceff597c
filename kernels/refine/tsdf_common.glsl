// Shared by the TSDF kernels (src/refine/tsdf): block keys, the block hash and its
// insertion. A block is 8×8×8 voxels; block (bx, by, bz) holds the voxels
// 8·b + (0..8) on each axis, and voxel g has its centre at (g + 0.5)·voxel_size.
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#extension GL_EXT_shader_atomic_int64 : require

#define BLOCK_SIDE 8
#define BLOCK_VOXELS 512
// Block coordinates must stay within ±KEY_RANGE (21 bits each in a key).
#define KEY_RANGE 1048000.0
// Linear probes an insertion tries before it reports the table as too full.
#define MAX_PROBES 64u

// The packed key of a block: bit 63 set (0 is the empty slot), then 21 bits of each
// coordinate in two's complement.
uint64_t block_key(ivec3 b) {
    uint64_t m = uint64_t(0x1FFFFFu);
    return (uint64_t(1u) << 63) | ((uint64_t(uint(b.x)) & m) << 42) | ((uint64_t(uint(b.y)) & m) << 21) |
           (uint64_t(uint(b.z)) & m);
}

// A mixing hash of the block coordinates (the table's slot is its low bits).
uint block_hash(ivec3 b) {
    uint h = (uint(b.x) * 0x9E3779B1u) ^ (uint(b.y) * 0x85EBCA77u) ^ (uint(b.z) * 0xC2B2AE3Du);
    h ^= h >> 15;
    h *= 0x2C1B3C6Du;
    h ^= h >> 12;
    h *= 0x297A2D39u;
    h ^= h >> 15;
    return h;
}
