"""Golden cases of `inverse_depth_warp` and `occlusion_mask` (DESIGN.md conventions)."""
import numpy as np


def rotation(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


def project(K, T, idepth, scale):
    """x_t = [K_s^-1 (u, v, 1); d], x_n = T x_t, p_n = K_s x_n(1:3) / x_n(3)."""
    s = 2.0 ** -scale
    fx, fy, cx, cy = K[0, 0] * s, K[1, 1] * s, K[0, 2] * s, K[1, 2] * s
    h, w = idepth.shape
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    xt = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(idepth), idepth])
    xn = np.einsum("ij,jhw->ihw", T, xt)
    front = xn[2] > 0
    z = np.where(front, xn[2], 1.0)
    p = np.stack([fx * xn[0] / z + cx, fy * xn[1] / z + cy])
    return xn, p, front


def bilinear(src, p, front):
    c, h, w = src.shape
    x0, y0 = np.floor(p[0]), np.floor(p[1])
    fx, fy = p[0] - x0, p[1] - y0
    out = np.zeros((c,) + p.shape[1:])
    for dx, dy, wt in [(0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)]:
        x, y = (x0 + dx).astype(np.int64), (y0 + dy).astype(np.int64)
        ok = front & (x >= 0) & (y >= 0) & (x < w) & (y < h)
        out += np.where(ok, wt, 0.0) * src[:, np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)]
    return out


def cases(rng):
    full_h, full_w = 24, 40
    K = np.array([[20.0, 0, (full_w - 1) / 2], [0, 20.0, (full_h - 1) / 2], [0, 0, 1]])
    for scale in (0, 1):
        h, w = -(-full_h // 2**scale), -(-full_w // 2**scale)
        T = np.eye(4)
        T[:3, :3] = rotation(*rng.uniform(-0.08, 0.08, 3))
        T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
        idepth = rng.uniform(0.2, 0.6, (h, w))
        idepth[rng.uniform(size=(h, w)) < 0.1] = 0.0  # background: a point at infinity
        idepth = idepth.astype(np.float32)
        src = rng.uniform(-1, 1, (3, h, w)).astype(np.float32)
        Kf, Tf = K.astype(np.float32), T.astype(np.float32)
        xn, p, front = project(Kf.astype(np.float64), Tf.astype(np.float64), idepth.astype(np.float64), scale)
        warped = bilinear(src.astype(np.float64), p, front)
        reproj = np.where(front, xn[3] / np.where(front, xn[2], 1.0), 0.0)
        valid = front & (p[0] >= 0) & (p[1] >= 0) & (p[0] <= w - 1) & (p[1] <= h - 1)
        yield {
            "name": f"inverse_depth_warp_scale{scale}",
            "op": "inverse_depth_warp",
            "params": {"scale": scale},
            "inputs": {"src": src[None], "idepth_t": idepth[None, None], "K": Kf, "T_nt": Tf},
            "outputs": {"warped": warped[None], "reproj": reproj[None, None], "valid": valid[None, None].astype(np.float32)},
            "tol": {"rel": 1e-4, "abs": 2e-4},
        }
        # Occlusion: ids from a small alphabet so that both outcomes occur.
        id_n = rng.integers(0, 3, (full_h, full_w)).astype(np.uint32)
        id_t = rng.integers(0, 3, (h, w)).astype(np.uint32)
        full = p / 2.0**-scale
        x = np.clip(np.floor(full[0] + 0.5), 0, full_w - 1).astype(np.int64)
        y = np.clip(np.floor(full[1] + 0.5), 0, full_h - 1).astype(np.int64)
        mask = valid & (id_t != 0) & (id_n[y, x] == id_t)
        yield {
            "name": f"occlusion_mask_scale{scale}",
            "op": "occlusion_mask",
            "params": {"scale": scale},
            "inputs": {"id_t": id_t[None, None], "id_n": id_n[None, None], "idepth_t": idepth[None, None], "K": Kf, "T_nt": Tf},
            "outputs": {"mask": mask[None, None].astype(np.float32)},
            "tol": {"rel": 0.0, "abs": 0.0},
        }
