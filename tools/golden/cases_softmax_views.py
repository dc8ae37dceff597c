"""Golden cases of `softmax_views` (x [V,N,1,H,W], mask [V,N,1,H,W] u32 -> y; dy -> dx).

Masked entries get weight 0; a pixel with every view masked gets 0 for all views."""
import numpy as np


def softmax_views(x, mask):
    keep = mask != 0
    top = np.where(keep, x, -np.inf).max(axis=0, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    e = np.where(keep, np.exp(x - top), 0.0)
    total = e.sum(axis=0, keepdims=True)
    return np.divide(e, total, out=np.zeros_like(e), where=total > 0)


def cases(rng):
    for name, shape in [("softmax_views_v4_n3_5x9", (4, 3, 1, 5, 9)), ("softmax_views_v2_n1_7x13", (2, 1, 1, 7, 13))]:
        x = rng.uniform(-3, 3, shape).astype(np.float32)
        mask = (rng.uniform(0, 1, shape) > 0.3).astype(np.uint32)
        mask[:, :, :, 0, :3] = 0  # a few pixels with every view masked
        dy = rng.uniform(-1, 1, shape).astype(np.float32)
        y = softmax_views(x.astype(np.float64), mask)
        dy64 = dy.astype(np.float64)
        dx = y * (dy64 - (y * dy64).sum(axis=0, keepdims=True))
        yield {
            "name": name,
            "op": "softmax_views",
            "params": {},
            "inputs": {"x": x, "mask": mask},
            "outputs": {"y": y},
            "grads": {"dy": dy, "dx": dx},
            "tol": {"rel": 1e-5, "abs": 1e-6},
        }
