#version 450
// The pool indices of a view's touched blocks (src/refine/tsdf/integrate.rs): one
// invocation per entry of the touched list that tsdf_allocate.comp wrote (table
// slots, each once) looks up the slot's pool index.
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;

layout(set = 0, binding = 0) readonly buffer Touched { uint touched[]; };      // [≥ count]: slots
layout(set = 0, binding = 1) readonly buffer SlotBlock { uint slot_block[]; }; // [slots]
layout(set = 0, binding = 2) writeonly buffer Blocks { uint blocks[]; };       // [count]
layout(push_constant) uniform Push { uint count; } p;

void main() {
    uint k = linear_index();
    if (k >= p.count) return;
    blocks[k] = slot_block[touched[k]];
}
