#version 450
#extension GL_EXT_samplerless_texture_functions : require  // textureBuffer, not samplerBuffer (build.rs)
// A block's tail in one pass (MODEL.md's blocks): y = ELU(GN_a(a) + s) with α = 1,
//   plain:    s = 0
//   residual: s = r              (Residual: ELU(x + GN(conv(…))))
//   normed:   s = GN_b(b)        (Projection, UpProjection: ELU(main + shortcut))
// GN_a and GN_b share the layout (the push constants of group_norm.glsl); their
// statistics come from group_norm_stats. The sum and the ELU are evaluated in the
// order of the separate ops (GN apply, add, ELU), so the result has their bits.
// Every input is read through a texel buffer: on lavapipe a gather, not a per-lane
// loop (also the plane's statistics, γ and β: measured faster than storage loads).
// The quads variants (planes of H·W a multiple of 4) give each invocation four
// consecutive values: one vec4 texel read per tensor and one vec4 store, where the
// scalar variants store one value per invocation (on lavapipe every store runs lane by
// lane).
// The shuffled variants read a (plain) or b (normed) before its pixel shuffle by 2: the
// UpProjection's convs to 4·C channels at H/2 × W/2, [N, 4C, H/2, W/2], whose shuffle
// (y[n, c, h, w] = x[n, 4c + 2(h%2) + w%2, h/2, w/2]) is then no pass of its own. The
// group's values are the same set either way (the 4·group_channels pre-shuffle
// channels of a group are contiguous), so its statistics come from the unshuffled
// tensor too. With quads (W a multiple of 4), a quad's four values are two pairs of
// neighbours in two pre-shuffle channels.
//! variant plain: PLAIN
//! variant residual: RESIDUAL
//! variant normed: NORMED
//! variant plain_quads: PLAIN QUADS
//! variant residual_quads: RESIDUAL QUADS
//! variant normed_quads: NORMED QUADS
//! variant plain_shuffled: PLAIN SHUFFLED_A
//! variant normed_shuffled: NORMED SHUFFLED_B
//! variant plain_shuffled_quads: PLAIN SHUFFLED_A QUADS
//! variant normed_shuffled_quads: NORMED SHUFFLED_B QUADS
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;
#include "group_norm.glsl"

// A shuffled input is read value by value: bound as a scalar texel buffer.
#if defined(QUADS)
#define T vec4
#define R r4
#define Y_ELEMENT vec4
#else
#define T float
#define R r
#define Y_ELEMENT float
#endif
#if defined(QUADS) && !defined(SHUFFLED_A)
#define A a4
#else
#define A a
#endif
#if defined(QUADS) && !defined(SHUFFLED_B)
#define B b4
#else
#define B b
#endif
layout(set = 0, binding = 0) uniform textureBuffer A;
layout(set = 0, binding = 1) uniform textureBuffer stats_a;
layout(set = 0, binding = 2) uniform textureBuffer gamma_a;
layout(set = 0, binding = 3) uniform textureBuffer beta_a;
#if defined(PLAIN)
layout(set = 0, binding = 4) writeonly buffer Y { Y_ELEMENT y[]; };
#elif defined(RESIDUAL)
layout(set = 0, binding = 4) uniform textureBuffer R;
layout(set = 0, binding = 5) writeonly buffer Y { Y_ELEMENT y[]; };
#elif defined(NORMED)
layout(set = 0, binding = 4) uniform textureBuffer B;
layout(set = 0, binding = 5) uniform textureBuffer stats_b;
layout(set = 0, binding = 6) uniform textureBuffer gamma_b;
layout(set = 0, binding = 7) uniform textureBuffer beta_b;
layout(set = 0, binding = 8) writeonly buffer Y { Y_ELEMENT y[]; };
#else
#error "norm_elu.comp needs PLAIN, RESIDUAL or NORMED"
#endif

#define load(t, i) texelFetch(t, int(i)).x
#if defined(QUADS)
#define load_t(t, i) texelFetch(t, int(i))
#else
#define load_t(t, i) texelFetch(t, int(i)).x
#endif

#if defined(SHUFFLED_A) || defined(SHUFFLED_B)
// The index in the pre-shuffle tensor of value e of output plane `plane`.
uint shuffled_index(uint plane, uint e) {
    uint oh = e / p.width;
    uint ow = e - oh * p.width;
    return (plane * 4 + (oh & 1) * 2 + (ow & 1)) * (p.hw / 4) + (oh >> 1) * (p.width / 2) + (ow >> 1);
}
#if defined(QUADS)
// Values e..e+3 (ow even): (c0, w), (c1, w), (c0, w + 1), (c1, w + 1), c1 = c0 + 1.
#define load_shuffled(t, s) vec4(load(t, s), load(t, (s) + p.hw / 4), load(t, (s) + 1), load(t, (s) + p.hw / 4 + 1))
#else
#define load_shuffled(t, s) load(t, s)
#endif
#endif

void main() {
    uint plane = plane_index();  // n * C + c
    uint j = plane_element();    // a value, or with QUADS a quad, of the plane
#if defined(QUADS)
    uint plane_len = p.hw / 4;
#else
    uint plane_len = p.hw;
#endif
    if (plane >= p.views * p.channels || j >= plane_len) return;
    uint c = plane % p.channels;
    uint group = (plane / p.channels) * p.groups + c / p.group_channels;
    uint i = plane * plane_len + j;
#if defined(QUADS)
    uint e = j * 4;  // the quad's first value in the plane
#else
    uint e = j;
#endif
#if defined(SHUFFLED_A)
    T a_value = load_shuffled(A, shuffled_index(plane, e));
#else
    T a_value = load_t(A, i);
#endif
#if defined(SHUFFLED_B)
    T b_value = load_shuffled(B, shuffled_index(plane, e));
#elif defined(NORMED)
    T b_value = load_t(B, i);
#endif
    T v = (a_value - load(stats_a, 2 * group)) * load(stats_a, 2 * group + 1) * load(gamma_a, c) + load(beta_a, c);
#if defined(RESIDUAL)
    v = load_t(R, i) + v;
#elif defined(NORMED)
    v = v + ((b_value - load(stats_b, 2 * group)) * load(stats_b, 2 * group + 1) * load(gamma_b, c) + load(beta_b, c));
#endif
#if defined(QUADS)
    y[i] = mix(1.0 * (exp(v) - 1.0), v, greaterThan(v, vec4(0.0)));
#else
    y[i] = v > 0.0 ? v : 1.0 * (exp(v) - 1.0);
#endif
}
