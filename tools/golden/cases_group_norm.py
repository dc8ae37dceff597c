"""Golden cases of `group_norm` (groups, eps; x, weight, bias -> y; dy -> dx, dweight, dbias).

Groups are contiguous blocks of C/groups channels (PyTorch's GroupNorm), population
variance, affine weight and bias per channel."""
import numpy as np


def group_norm(x, groups, eps, weight, bias):
    n, c, h, w = x.shape
    g = x.reshape(n, groups, -1)
    mean = g.mean(axis=2, keepdims=True)
    var = ((g - mean) ** 2).mean(axis=2, keepdims=True)
    rstd = 1.0 / np.sqrt(var + eps)
    xhat = ((g - mean) * rstd).reshape(n, c, h, w)
    return xhat * weight[None, :, None, None] + bias[None, :, None, None], xhat, rstd


def group_norm_backward(x, groups, eps, weight, dy):
    n, c, h, w = x.shape
    _, xhat, rstd = group_norm(x, groups, eps, weight, np.zeros(c))
    dbias = dy.sum(axis=(0, 2, 3))
    dweight = (dy * xhat).sum(axis=(0, 2, 3))
    gdy = (dy * weight[None, :, None, None]).reshape(n, groups, -1)
    xh = xhat.reshape(n, groups, -1)
    a = gdy.mean(axis=2, keepdims=True)
    b = (gdy * xh).mean(axis=2, keepdims=True)
    dx = (rstd * (gdy - a - xh * b)).reshape(n, c, h, w)
    return dx, dweight, dbias


def cases(rng):
    for name, shape, groups, eps, offset, spread in [
        ("group_norm_2x6x5x7_g3", (2, 6, 5, 7), 3, 1e-5, 0.0, 1.0),
        ("group_norm_1x16x12x9_g8_offset", (1, 16, 12, 9), 8, 1e-5, 2.0, 3.0),
        ("group_norm_3x4x3x5_g2_eps1e-3", (3, 4, 3, 5), 2, 1e-3, 0.0, 0.5),
    ]:
        x = (offset + spread * rng.uniform(-1, 1, shape)).astype(np.float32)
        weight = rng.uniform(0.5, 1.5, shape[1]).astype(np.float32)
        bias = rng.uniform(-0.5, 0.5, shape[1]).astype(np.float32)
        dy = rng.uniform(-1, 1, shape).astype(np.float32)
        x64, w64, b64, dy64 = (a.astype(np.float64) for a in (x, weight, bias, dy))
        y, _, _ = group_norm(x64, groups, eps, w64, b64)
        dx, dweight, dbias = group_norm_backward(x64, groups, eps, w64, dy64)
        yield {
            "name": name,
            "op": "group_norm",
            "params": {"groups": groups, "eps": eps},
            "inputs": {"x": x, "weight": weight, "bias": bias},
            "outputs": {"y": y},
            "grads": {"dy": dy, "dx": dx, "dweight": dweight, "dbias": dbias},
            "tol": {"rel": 1e-4, "abs": 1e-5},
        }
