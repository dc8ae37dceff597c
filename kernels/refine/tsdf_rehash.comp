#version 450
// Rebuilds the TSDF block hash table after it grew (src/refine/tsdf/integrate.rs):
// one invocation per pool block inserts the block's key into the new, empty table and
// records its pool index in the slot.
#include "common.glsl"
#include "tsdf_common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Coords { int coords[]; };  // [capacity, 3]
layout(set = 0, binding = 1) buffer Keys { uint64_t keys[]; };          // [slots], zeroed
layout(set = 0, binding = 2) buffer Counter { uint counter[]; };        // counter[1]: too full
layout(set = 0, binding = 3) writeonly buffer SlotBlock { uint slot_block[]; };  // [slots]
layout(push_constant) uniform Push { uint blocks; uint table_mask; } p;

void main() {
    uint b = linear_index();
    if (b >= p.blocks) return;
    ivec3 cell = ivec3(coords[3u * b], coords[3u * b + 1u], coords[3u * b + 2u]);
    uint64_t key = block_key(cell);
    uint slot = block_hash(cell) & p.table_mask;
    for (uint probe = 0u; probe < MAX_PROBES; probe++) {
        uint64_t prev = atomicCompSwap(keys[slot], uint64_t(0u), key);
        if (prev == uint64_t(0u)) {
            slot_block[slot] = b;
            return;
        }
        if (prev == key) return;
        slot = (slot + 1u) & p.table_mask;
    }
    atomicOr(counter[1], 1u);
}
