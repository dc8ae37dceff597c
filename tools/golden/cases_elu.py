"""Golden cases of `elu` (alpha; x -> y; dy -> dx)."""
import numpy as np


def elu(x, alpha):
    return np.where(x > 0, x, alpha * np.expm1(np.minimum(x, 0)))


def cases(rng):
    for name, shape, alpha in [("elu_7x13", (7, 13), 1.0), ("elu_nchw_alpha0.5", (2, 3, 5, 9), 0.5)]:
        x = rng.uniform(-3, 3, shape).astype(np.float32)
        dy = rng.uniform(-1, 1, shape).astype(np.float32)
        x64 = x.astype(np.float64)
        y = elu(x64, alpha)
        dx = dy * np.where(x64 > 0, 1.0, alpha * np.exp(np.minimum(x64, 0)))
        yield {
            "name": name,
            "op": "elu",
            "params": {"alpha": alpha},
            "inputs": {"x": x},
            "outputs": {"y": y},
            "grads": {"dy": dy, "dx": dx},
            "tol": {"rel": 1e-5, "abs": 1e-6},
        }
