"""Golden cases of `dynamic_filter` (f [N,D,H,W], x [N,4,H,W], w [N,D,D+4] -> y; dy -> df, dx, dw)."""
import numpy as np


def dynamic_filter(f, x, w):
    inp = np.concatenate([f, x], axis=1)  # [N, D+4, H, W]
    return np.einsum("nij,njhw->nihw", w, inp)


def cases(rng):
    for name, (n, d, h, w_) in [("dynamic_filter_d3_5x9", (2, 3, 5, 9)), ("dynamic_filter_d32_7x13", (3, 32, 7, 13))]:
        f = rng.uniform(-1, 1, (n, d, h, w_)).astype(np.float32)
        x = rng.uniform(-1, 1, (n, 4, h, w_)).astype(np.float32)
        w = rng.uniform(-1, 1, (n, d, d + 4)).astype(np.float32)
        dy = rng.uniform(-1, 1, (n, d, h, w_)).astype(np.float32)
        f64, x64, w64, dy64 = (a.astype(np.float64) for a in (f, x, w, dy))
        y = dynamic_filter(f64, x64, w64)
        din = np.einsum("nij,nihw->njhw", w64, dy64)
        dw = np.einsum("nihw,njhw->nij", dy64, np.concatenate([f64, x64], axis=1))
        yield {
            "name": name,
            "op": "dynamic_filter",
            "params": {},
            "inputs": {"f": f, "x": x, "w": w},
            "outputs": {"y": y},
            "grads": {"dy": dy, "df": din[:, :d], "dx": din[:, d:], "dw": dw},
            "tol": {"rel": 1e-4, "abs": 1e-4},
        }
