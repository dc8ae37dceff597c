"""Golden cases of `linear` (x [B, in], weight [out, in], bias [out] -> y; dy -> dx, dweight, dbias):
y = x @ weight.T + bias, the layout of PyTorch's nn.Linear."""
import numpy as np


def cases(rng):
    for name, (batch, inputs, outputs), with_bias in [
        ("linear_5x12x7", (5, 12, 7), True),
        ("linear_48x128x80", (48, 128, 80), True),
        ("linear_3x9x4_nobias", (3, 9, 4), False),
    ]:
        x = rng.uniform(-1, 1, (batch, inputs)).astype(np.float32)
        weight = rng.uniform(-1, 1, (outputs, inputs)).astype(np.float32)
        bias = rng.uniform(-1, 1, outputs).astype(np.float32)
        dy = rng.uniform(-1, 1, (batch, outputs)).astype(np.float32)
        x64, w64, b64, dy64 = (a.astype(np.float64) for a in (x, weight, bias, dy))
        y = x64 @ w64.T + (b64 if with_bias else 0.0)
        inputs_ = {"x": x, "weight": weight}
        grads = {"dy": dy, "dx": dy64 @ w64, "dweight": dy64.T @ x64}
        if with_bias:
            inputs_["bias"] = bias
            grads["dbias"] = dy64.sum(axis=0)
        yield {
            "name": name,
            "op": "linear",
            "params": {},
            "inputs": inputs_,
            "outputs": {"y": y},
            "grads": grads,
            "tol": {"rel": 1e-4, "abs": 1e-5},
        }
