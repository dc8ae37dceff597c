#version 450
// A block's tail in one pass (MODEL.md's blocks): y = ELU(GN_a(a) + s) with α = 1,
//   plain:    s = 0
//   residual: s = r              (Residual: ELU(x + GN(conv(…))))
//   normed:   s = GN_b(b)        (Projection, UpProjection: ELU(main + shortcut))
// GN_a and GN_b share the layout (the push constants of group_norm.glsl); their
// statistics come from group_norm_stats. The sum and the ELU are evaluated in the
// order of the separate ops (GN apply, add, ELU), so the result has their bits.
// Every input is read through a texel buffer: on lavapipe a gather, not a per-lane
// loop (also the plane's statistics, γ and β: measured faster than storage loads).
//! variant plain: PLAIN
//! variant residual: RESIDUAL
//! variant normed: NORMED
#include "common.glsl"
layout(local_size_x = WG_SIZE) in;
#include "group_norm.glsl"

layout(set = 0, binding = 0) uniform samplerBuffer a;
layout(set = 0, binding = 1) uniform samplerBuffer stats_a;
layout(set = 0, binding = 2) uniform samplerBuffer gamma_a;
layout(set = 0, binding = 3) uniform samplerBuffer beta_a;
#if defined(PLAIN)
layout(set = 0, binding = 4) writeonly buffer Y { float y[]; };
#elif defined(RESIDUAL)
layout(set = 0, binding = 4) uniform samplerBuffer r;
layout(set = 0, binding = 5) writeonly buffer Y { float y[]; };
#elif defined(NORMED)
layout(set = 0, binding = 4) uniform samplerBuffer b;
layout(set = 0, binding = 5) uniform samplerBuffer stats_b;
layout(set = 0, binding = 6) uniform samplerBuffer gamma_b;
layout(set = 0, binding = 7) uniform samplerBuffer beta_b;
layout(set = 0, binding = 8) writeonly buffer Y { float y[]; };
#else
#error "norm_elu.comp needs PLAIN, RESIDUAL or NORMED"
#endif

#define load(t, i) texelFetch(t, int(i)).x

void main() {
    uint plane = plane_index();  // n * C + c
    uint j = plane_element();
    if (plane >= p.views * p.channels || j >= p.hw) return;
    uint c = plane % p.channels;
    uint group = (plane / p.channels) * p.groups + c / p.group_channels;
    uint i = plane * p.hw + j;
    float v = (load(a, i) - load(stats_a, 2 * group)) * load(stats_a, 2 * group + 1) * load(gamma_a, c) + load(beta_a, c);
#if defined(RESIDUAL)
    v = load(r, i) + v;
#elif defined(NORMED)
    v = v + ((load(b, i) - load(stats_b, 2 * group)) * load(stats_b, 2 * group + 1) * load(gamma_b, c) + load(beta_b, c));
#endif
    y[i] = v > 0.0 ? v : 1.0 * (exp(v) - 1.0);
}
