#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// conv2d backward to the weight of a 1×1 conv to one output channel (stride 1, no
// padding or groups; h·w % 4 == 0): dweight[0, c] = Σ_{b, pixel} dy[b, 0, pixel] ·
// x[b, c, pixel]. A workgroup takes CB input channels and one chunk of the images'
// quads of four flattened pixels; each invocation every 64th quad of the chunk, reading
// dy and x four floats a fetch. The 64 invocations' sums are then added in shared
// memory in a fixed tree (deterministic) and written to partial[chunk] (shape
// [chunks, C_in]), which sum_chunks.comp adds in order. The subgroup grad-weight
// kernel put the one output channel on one lane of eight instead.
#include "conv2d.glsl"
#define CB 8
layout(local_size_x = CONV_WG) in;

layout(set = 0, binding = 0) uniform textureBuffer X4;
layout(set = 0, binding = 1) uniform textureBuffer DY4;
layout(set = 0, binding = 2) writeonly buffer Partial { float partial[]; };

shared float sums[CONV_WG * CB];

void main() {
    uint i = gl_LocalInvocationIndex;
    uint cblocks = div_up(p.c_in, CB);
    uint wg = workgroup_index();
    uint cb = wg % cblocks, chunk = wg / cblocks;
    bool live = chunk < p.chunks;
    uint c0 = cb * CB;
    uint quads = p.h * p.w / 4;
    uint total = p.n * quads;
    uint q0 = min(chunk, p.chunks) * total / p.chunks, q1 = live ? (chunk + 1) * total / p.chunks : q0;
    vec4 acc[CB];
    for (uint j = 0; j < CB; ++j) acc[j] = vec4(0.0);
    for (uint q = q0 + i; q < q1; q += CONV_WG) {
        uint b = q / quads, qi = q % quads;
        vec4 d = texelFetch(DY4, int(q));
        uint xq = (b * p.c_in + c0) * quads + qi;
        for (uint j = 0; j < CB; ++j) {
            // Channels past C_in read the last one and are never stored.
            acc[j] += d * texelFetch(X4, int(min(xq + j * quads, (b * p.c_in + p.c_in - 1) * quads + qi)));
        }
    }
    for (uint j = 0; j < CB; ++j) sums[i * CB + j] = dot(acc[j], vec4(1.0));
    barrier();
    for (uint half_ = CONV_WG / 2; half_ > 0; half_ /= 2) {
        if (i < half_) {
            for (uint j = 0; j < CB; ++j) sums[i * CB + j] += sums[(i + half_) * CB + j];
        }
        barrier();
    }
    if (live && i < CB && c0 + i < p.c_in) partial[chunk * p.c_in + c0 + i] = sums[i];
}
