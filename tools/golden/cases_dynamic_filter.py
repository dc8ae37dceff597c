"""Golden cases of `dynamic_filter` (f [N,D,H,W], x [N,4,H,W], w [N,D,D+4], optionally
b [N,D] -> y; dy -> df, dx, dw, and db with a bias)."""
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
    # With a bias (the fused transform's beta), drawn after the cases above so that
    # their files stay as they were.
    n, d, h, w_ = 2, 8, 6, 10
    f, x, w, b, dy = (rng.uniform(-1, 1, s).astype(np.float32) for s in ((n, d, h, w_), (n, 4, h, w_), (n, d, d + 4), (n, d), (n, d, h, w_)))
    f64, x64, w64, b64, dy64 = (a.astype(np.float64) for a in (f, x, w, b, dy))
    din = np.einsum("nij,nihw->njhw", w64, dy64)
    yield {
        "name": "dynamic_filter_bias_d8_6x10",
        "op": "dynamic_filter",
        "params": {},
        "inputs": {"f": f, "x": x, "w": w, "b": b},
        "outputs": {"y": dynamic_filter(f64, x64, w64) + b64[:, :, None, None]},
        "grads": {
            "dy": dy,
            "df": din[:, :d],
            "dx": din[:, d:],
            "dw": np.einsum("nihw,njhw->nij", dy64, np.concatenate([f64, x64], axis=1)),
            "db": dy64.sum(axis=(2, 3)),
        },
        "tol": {"rel": 1e-4, "abs": 1e-4},
    }
