"""MODEL.md's training loss and step in PyTorch, as src/train/loss.rs and the trainer
record them, for timing the training step beside `mvrefine bench train-step`
(train_bench.py): L = L_data + 0.1·L_grad + 0.1·L_gc + 1e-6·L_reg, then clipping of the
global gradient norm at 80 and Adam (β 0.9, 0.999, ε 1e-8).

- data: berHu(Δ* − Δ) over V = {d_hq > 0}, c = 0.2·max|Δ* − Δ| over V (a constant);
- gradient: ½(|Sx(Δ*) − Sx(Δ)| + |Sy(Δ*) − Sy(Δ)|), un-normalised 3×3 Sobel, over
  the pixels whose whole 3×3 neighbourhood is inside the image and in V;
- consistency: per ordered pair (t, n ≠ t), d*_n warped into t with d*_t as the depth
  (scale 0, bilinear) against x_n(4)/x_n(3), over the pixels co-visible by the
  low-quality ids and valid with the predicted depth; one mean over all pairs;
  gradients reach d*_n and d*_t (through the reprojection and the sampling position);
- regulariser: Σ w² over conv and linear weights.
"""

import torch
import torch.nn.functional as F

GRADIENT_WEIGHT, CONSISTENCY_WEIGHT, REGULARISER_WEIGHT = 0.1, 0.1, 1e-6
BERHU_THRESHOLD = 0.2
CLIP_NORM = 80.0


def berhu(pred, target, valid):
    e = (pred - target)[valid]
    a = e.abs()
    c = BERHU_THRESHOLD * a.max().detach() if a.numel() else a.new_zeros(())
    return torch.where(a <= c, a, (e * e + c * c) / (2 * c)).mean()


def sobel(x):
    """[N, 1, H, W] → [N, 2, H−2, W−2]: Sx, Sy over the interior."""
    sx = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], dtype=x.dtype, device=x.device)
    return F.conv2d(x, torch.stack((sx, sx.t())).unsqueeze(1))


def gradient(pred, target, valid):
    interior = F.conv2d(valid.to(pred.dtype), torch.ones(1, 1, 3, 3, dtype=pred.dtype, device=pred.device)) == 9
    g = (sobel(pred) - sobel(target)).abs()
    return (0.5 * (g[:, 0:1] + g[:, 1:2]))[interior].mean()


def consistency(net, idepth, lq_masks, ids, intrinsics, poses, b, v):
    """idepth [N, 1, H, W] (d*); lq_masks: per candidate k, the low-quality geometry's
    co-visibility mask at scale 0 [N, 1, H, W]."""
    predicted = net._geometry_in(idepth.dtype, idepth[:, 0], ids, intrinsics, poses, b, v, 1)[0]
    maps, sets = [], []
    for cand, mask in zip(predicted, lq_masks):
        warped = net._warp(idepth, cand)
        xn = cand["xn"]
        z = torch.where(cand["front"], xn[:, 2:3], torch.ones_like(xn[:, 2:3]))
        maps.append((warped - xn[:, 3:4] / z).abs())
        sets.append(mask & cand["valid"])
    return torch.cat(maps)[torch.cat(sets)].mean()


def regulariser(net):
    return sum((p * p).sum() for name, p in net.named_parameters() if name.endswith("weight") and p.dim() > 1)


def loss(net, inputs, delta_target, valid):
    """The whole loss of one batch: (total, parts dict). inputs = (features, ids, K,
    poses) as MVNet.forward takes them; delta_target, valid [N, 1, H, W]."""
    features = inputs[0]
    b, v, _, h, w = features.shape
    delta, idepth = net(*inputs)
    delta, idepth = delta.reshape(b * v, 1, h, w), idepth.reshape(b * v, 1, h, w)
    parts = {"data": berhu(delta, delta_target, valid), "gradient": gradient(delta, delta_target, valid)}
    if v > 1:
        x, ids, intrinsics, poses = net.flat_inputs(*inputs)
        lq = net.last_geometry[0] if net.last_geometry else net._geometry_in(x.dtype, x[:, 0], ids, intrinsics, poses, b, v, 1)[0]
        parts["consistency"] = consistency(net, idepth, [c["mask"] for c in lq], ids, intrinsics, poses, b, v)
    else:
        parts["consistency"] = delta.new_zeros(())
    parts["regulariser"] = regulariser(net)
    total = parts["data"] + GRADIENT_WEIGHT * parts["gradient"] + CONSISTENCY_WEIGHT * parts["consistency"] + REGULARISER_WEIGHT * parts["regulariser"]
    return total, parts


def optimizer(net, lr=1e-4):
    return torch.optim.Adam(net.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8)


def step(net, opt, inputs, delta_target, valid):
    """One training step; returns the total loss (a tensor: reading it waits for it)."""
    opt.zero_grad(set_to_none=True)
    total, _ = loss(net, inputs, delta_target, valid)
    total.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), CLIP_NORM)
    opt.step()
    return total.detach()
