// Shared by the warp and occlusion kernels: the geometry of one ordered view pair
// (target t, source n) at pyramid scale s (DESIGN.md):
//   x_t = [K_s⁻¹ (u, v, 1); d_t],  x_n = T_{n,t} x_t,  p_n = K_s x_n(1:3) / x_n(3)
// with (u, v) = (j, i) and K_s = diag(2^-s, 2^-s, 1) K.
// Per pair, `geometry` holds 24 floats: target fx fy cx cy, source fx fy cx cy (full
// resolution), then T_{n,t} row-major; `pairs` holds (target view, source view).

layout(set = 0, binding = 0) readonly buffer Geometry { float geometry[]; };
layout(set = 0, binding = 1) readonly buffer Pairs { uint pairs[]; };

struct Projection {
    vec4 xn;      // the point in the source camera
    vec2 p;       // its pixel position in the source view at scale s
    bool front;   // x_n(3) > 0
};

Projection project_pair(uint q, uint i, uint j, float d, float scale) {
    uint g = 24 * q;
    float tfx = geometry[g] * scale, tfy = geometry[g + 1] * scale, tcx = geometry[g + 2] * scale, tcy = geometry[g + 3] * scale;
    float sfx = geometry[g + 4] * scale, sfy = geometry[g + 5] * scale, scx = geometry[g + 6] * scale, scy = geometry[g + 7] * scale;
    vec4 xt = vec4((float(j) - tcx) / tfx, (float(i) - tcy) / tfy, 1.0, d);
    Projection r;
    for (int k = 0; k < 4; ++k) {
        uint row = g + 8 + 4 * k;
        r.xn[k] = dot(vec4(geometry[row], geometry[row + 1], geometry[row + 2], geometry[row + 3]), xt);
    }
    r.front = r.xn.z > 0.0;
    r.p = r.front ? vec2(sfx * r.xn.x / r.xn.z + scx, sfy * r.xn.y / r.xn.z + scy) : vec2(-1e9);
    return r;
}

bool inside(vec2 p, uint width, uint height) {
    return p.x >= 0.0 && p.y >= 0.0 && p.x <= float(width - 1) && p.y <= float(height - 1);
}
