#version 450
// TSDF block allocation (src/refine/tsdf/integrate.rs), one invocation per pixel: the
// ray segment [z − τ, z + τ] around the pixel's surface point (z = 1/d, the start
// clamped at 0) is walked block by block (Amanatides–Woo), and every block it crosses
// is inserted into the hash table (open addressing, linear probing, one
// atomicCompSwap on the 64-bit packed key per probe). The invocation that inserts a
// key takes the next pool index from counter[0] and writes the block's coordinates
// there if the pool has room; otherwise the host sees counter[0] > capacity, grows the
// pool and the table and runs the view again. A probe sequence longer than MAX_PROBES
// sets counter[1] (the host grows the table). Which pool index a block gets depends
// on scheduling; the set of blocks does not.
//
// The touched list: every slot whose block a segment of this pass crosses (found or
// inserted) has its stamp exchanged for the pass's stamp; the one invocation that
// changes it appends the slot to `touched` (counter[2] counts them), so each block
// the view reaches is listed once, whatever the order. The inserter also records the
// slot's pool index in `slot_block`; tsdf_touched.comp turns the listed slots into
// pool indices after this pass (a finder cannot wait for the inserter's write here).
#include "common.glsl"
#include "tsdf_common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Depth { float idepth[]; };  // [H·W]
layout(set = 0, binding = 1) buffer Keys { uint64_t keys[]; };           // [slots], 0 = empty
layout(set = 0, binding = 2) writeonly buffer Coords { int coords[]; };  // [capacity, 3]
layout(set = 0, binding = 3) buffer Counter { uint counter[]; };         // [blocks, too full, touched, -]
layout(set = 0, binding = 4) writeonly buffer SlotBlock { uint slot_block[]; };  // [slots]: pool index
layout(set = 0, binding = 5) buffer Stamps { uint stamps[]; };          // [slots]: last pass that reached it
layout(set = 0, binding = 6) writeonly buffer Touched { uint touched[]; };  // [capacity]: slots
layout(push_constant) uniform Push {
    vec4 row0;        // world_from_camera rows (rotation, translation in w)
    vec4 row1;
    vec4 row2;
    vec4 intrinsics;  // fx, fy, cx, cy
    uint width;
    uint height;
    float min_idepth; // 1 / max depth, or 0
    float truncation;
    float inv_block;  // 1 / (8 · voxel size)
    uint table_mask;  // slots − 1 (slots a power of two)
    uint capacity;    // blocks the pool holds
    uint max_steps;   // bound on the blocks one segment crosses
    uint stamp;       // this pass's stamp (never 0, new for every pass)
} p;

// Lists the slot once per pass (see the header).
void touch(uint slot) {
    if (atomicExchange(stamps[slot], p.stamp) != p.stamp) {
        uint k = atomicAdd(counter[2], 1u);
        if (k < p.capacity) touched[k] = slot;
    }
}

void insert(ivec3 cell) {
    uint64_t key = block_key(cell);
    uint slot = block_hash(cell) & p.table_mask;
    for (uint probe = 0u; probe < MAX_PROBES; probe++) {
        uint64_t prev = atomicCompSwap(keys[slot], uint64_t(0u), key);
        if (prev == uint64_t(0u)) {
            uint index = atomicAdd(counter[0], 1u);
            slot_block[slot] = index;
            if (index < p.capacity) {
                coords[3u * index] = cell.x;
                coords[3u * index + 1u] = cell.y;
                coords[3u * index + 2u] = cell.z;
            }
            touch(slot);
            return;
        }
        if (prev == key) {
            touch(slot);
            return;
        }
        slot = (slot + 1u) & p.table_mask;
    }
    atomicOr(counter[1], 1u);
}

void main() {
    uint px = linear_index();
    if (px >= p.width * p.height) return;
    float d = idepth[px];
    if (!(d > 0.0) || isinf(d) || d < p.min_idepth) return;
    float z = 1.0 / d;
    uint i = px / p.width, j = px - i * p.width;
    vec3 rc = vec3((float(j) - p.intrinsics.z) / p.intrinsics.x, (float(i) - p.intrinsics.w) / p.intrinsics.y, 1.0);
    vec3 rw = vec3(dot(p.row0.xyz, rc), dot(p.row1.xyz, rc), dot(p.row2.xyz, rc));
    vec3 c = vec3(p.row0.w, p.row1.w, p.row2.w);
    vec3 a = (c + rw * max(z - p.truncation, 0.0)) * p.inv_block;
    vec3 b = (c + rw * (z + p.truncation)) * p.inv_block;
    if (any(greaterThan(max(abs(a), abs(b)), vec3(KEY_RANGE)))) return;

    ivec3 cell = ivec3(floor(a));
    ivec3 last = ivec3(floor(b));
    vec3 dir = b - a;
    ivec3 stp = ivec3(sign(dir));
    vec3 tmax = vec3(2.0), tdelta = vec3(2.0);  // an axis the segment does not move along never steps
    for (int k = 0; k < 3; k++) {
        if (dir[k] != 0.0) {
            float next = float(cell[k]) + (dir[k] > 0.0 ? 1.0 : 0.0);
            tmax[k] = (next - a[k]) / dir[k];
            tdelta[k] = abs(1.0 / dir[k]);
        }
    }
    for (uint n = 0u; n < p.max_steps; n++) {
        insert(cell);
        if (all(equal(cell, last))) break;
        int axis = tmax.x < tmax.y ? (tmax.x < tmax.z ? 0 : 2) : (tmax.y < tmax.z ? 1 : 2);
        if (tmax[axis] > 1.0) break;
        cell[axis] += stp[axis];
        tmax[axis] += tdelta[axis];
    }
}
