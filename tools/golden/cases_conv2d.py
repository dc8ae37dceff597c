"""Golden cases of `conv2d` (stride, padding, dilation, groups; x, weight[, bias] -> y;
dy -> dx, dweight[, dbias]), NCHW, weight [C_out, C_in/groups, kh, kw], PyTorch semantics."""
import numpy as np


def conv2d(x, w, b, stride, padding, dilation, groups):
    n, c_in, h, wd = x.shape
    c_out, cin_g, kh, kw = w.shape
    cout_g = c_out // groups
    ho = (h + 2 * padding - dilation * (kh - 1) - 1) // stride + 1
    wo = (wd + 2 * padding - dilation * (kw - 1) - 1) // stride + 1
    xp = np.pad(x, ((0, 0), (0, 0), (padding, padding), (padding, padding)))
    y = np.zeros((n, c_out, ho, wo))
    for g in range(groups):
        xg = xp[:, g * cin_g:(g + 1) * cin_g]
        wg = w[g * cout_g:(g + 1) * cout_g]
        for ky in range(kh):
            for kx in range(kw):
                y0, x0 = ky * dilation, kx * dilation
                patch = xg[:, :, y0:y0 + stride * (ho - 1) + 1:stride, x0:x0 + stride * (wo - 1) + 1:stride]
                y[:, g * cout_g:(g + 1) * cout_g] += np.einsum("nchw,oc->nohw", patch, wg[:, :, ky, kx])
    if b is not None:
        y += b[None, :, None, None]
    return y


def conv2d_backward(x, w, dy, stride, padding, dilation, groups):
    """dx, dweight, dbias of loss = sum(dy * conv2d(x, w, b)): the adjoint of each patch product."""
    n, c_in, h, wd = x.shape
    c_out, cin_g, kh, kw = w.shape
    cout_g = c_out // groups
    ho, wo = dy.shape[2:]
    xp = np.pad(x, ((0, 0), (0, 0), (padding, padding), (padding, padding)))
    dxp = np.zeros_like(xp)
    dw = np.zeros_like(w)
    for g in range(groups):
        cs = slice(g * cin_g, (g + 1) * cin_g)
        os = slice(g * cout_g, (g + 1) * cout_g)
        for ky in range(kh):
            for kx in range(kw):
                y0, x0 = ky * dilation, kx * dilation
                sy = slice(y0, y0 + stride * (ho - 1) + 1, stride)
                sx = slice(x0, x0 + stride * (wo - 1) + 1, stride)
                dw[os, :, ky, kx] = np.einsum("nohw,nchw->oc", dy[:, os], xp[:, cs, sy, sx])
                dxp[:, cs, sy, sx] += np.einsum("nohw,oc->nchw", dy[:, os], w[os, :, ky, kx])
    dx = dxp[:, :, padding:padding + h, padding:padding + wd]
    return dx, dw, dy.sum(axis=(0, 2, 3))


def cases(rng):
    specs = [
        # name, x shape, (c_out, kh, kw), params, bias
        ("conv2d_stride2_bias", (1, 3, 9, 11), (4, 3, 3), dict(stride=2, padding=1, dilation=1, groups=1), True),
        ("conv2d_groups2_7x7", (2, 4, 7, 13), (6, 7, 7), dict(stride=1, padding=3, dilation=1, groups=2), False),
        ("conv2d_depthwise_dilation2", (1, 5, 8, 10), (5, 3, 3), dict(stride=1, padding=2, dilation=2, groups=5), True),
    ]
    for name, x_shape, (c_out, kh, kw), params, has_bias in specs:
        g = params["groups"]
        x = rng.uniform(-1, 1, x_shape).astype(np.float32)
        w = rng.uniform(-1, 1, (c_out, x_shape[1] // g, kh, kw)).astype(np.float32)
        b = rng.uniform(-1, 1, (c_out,)).astype(np.float32) if has_bias else None
        x64, w64 = x.astype(np.float64), w.astype(np.float64)
        b64 = b.astype(np.float64) if has_bias else None
        y = conv2d(x64, w64, b64, **params)
        dy = rng.uniform(-1, 1, y.shape).astype(np.float32)
        dx, dw, db = conv2d_backward(x64, w64, dy.astype(np.float64), **params)
        inputs = {"x": x, "weight": w}
        grads = {"dy": dy, "dx": dx, "dweight": dw}
        if has_bias:
            inputs["bias"] = b
            grads["dbias"] = db
        yield {
            "name": name,
            "op": "conv2d",
            "params": params,
            "inputs": inputs,
            "outputs": {"y": y},
            "grads": grads,
            "tol": {"rel": 1e-4, "abs": 1e-5},
        }
