"""Golden cases of `pixel_shuffle` (factor; x -> y; dy -> dx), PyTorch's channel order:
y[n, c, h*r + i, w*r + j] = x[n, c*r*r + i*r + j, h, w]."""
import numpy as np


def pixel_shuffle(x, r):
    n, crr, h, w = x.shape
    c = crr // (r * r)
    return x.reshape(n, c, r, r, h, w).transpose(0, 1, 4, 2, 5, 3).reshape(n, c, h * r, w * r)


def pixel_unshuffle(y, r):
    n, c, hr, wr = y.shape
    h, w = hr // r, wr // r
    return y.reshape(n, c, h, r, w, r).transpose(0, 1, 3, 5, 2, 4).reshape(n, c * r * r, h, w)


def cases(rng):
    for name, shape, r in [("pixel_shuffle_2x8x3x5_r2", (2, 8, 3, 5), 2), ("pixel_shuffle_1x18x4x3_r3", (1, 18, 4, 3), 3)]:
        x = rng.uniform(-1, 1, shape).astype(np.float32)
        y = pixel_shuffle(x, r)
        dy = rng.uniform(-1, 1, y.shape).astype(np.float32)
        yield {
            "name": name,
            "op": "pixel_shuffle",
            "params": {"factor": r},
            "inputs": {"x": x},
            "outputs": {"y": y},
            "grads": {"dy": dy, "dx": pixel_unshuffle(dy, r)},
            "tol": {"rel": 0.0, "abs": 0.0},
        }
