"""mvrefine's network (the design notes' MODEL.md, with the project's choices of
docs/model.md) in PyTorch on the CPU: the side-by-side reference of `check.py` and the
timing of `bench.py`.

    import mvnet
    net = mvnet.load("w.safetensors", dtype=torch.float64)      # an mvrefine checkpoint
    inputs = mvnet.read_input("in.safetensors")                  # what `mvrefine forward` reads
    delta, idepth = net(*inputs)                                 # [B, V, 1, H, W] each

Every parameter is a module attribute under mvrefine's dotted name
(`encoder.s1.res2.conv1.weight`, `transform.mlp.3.bias`, ...), so a checkpoint loads
with `load_state_dict(strict=True)` once Adam's moments (`optimizer.*`) are left out;
`config.model` in the checkpoint's metadata names the preset, aggregation and transform.

What mvrefine does, and so what this does (src/model/, src/geometry/warp.rs,
kernels/geometry/*.comp):

- d_lq (channel 0) normalised per view over all pixels (population std, clamped at
  1e-6); Δ* = std·Δ̂, d* = max(d_lq + Δ*, 0).
- The encoder runs per view; S0..S3 and E are aggregated over the views of each
  location (B locations × V views, location-major); the next encoder stage takes the
  un-aggregated map. The decoder concatenates [up-projection; aggregated skip].
- Candidate k = 1..V−1 of target t is source view (t + k) mod V; candidate 0 is t.
- Scale s: the target's raw d_lq and ids sub-sampled with stride 2^s (pixel (i, j) is
  full-resolution pixel (2^s·i, 2^s·j)), K_s = diag(2^-s, 2^-s, 1)·K, pixel centres at
  (u, v) = (j, i). x_t = [K_s⁻¹(u, v, 1); d], x_n = T_{n,t}·x_t with T_{n,t} = P_n⁻¹·P_t
  (P_n⁻¹ as the rigid inverse [Rᵀ | −Rᵀt], in f64 from the f32 poses), p_n = K_s·x_n(1:3)/x_n(3).
- Warp: bilinear at p_n, each of the four taps outside the source image contributes
  zero (so a point just outside gets a partial value), everything zero behind the
  camera (x_n(3) ≤ 0); x_n is kept as computed (also behind the camera).
- Mask: x_n(3) > 0 ∧ p_n ∈ [0, W_s−1]×[0, H_s−1] ∧ id_t ≠ 0 ∧ id_n(full resolution,
  at (min(⌊2^s·p_x + ½⌋, W−1), min(⌊2^s·p_y + ½⌋, H−1))) = id_t.
- average: (F_t + Σ m·G)/(1 + Σ m); attention: scorer on [F_t; G] (and [F_t; F_t]),
  softmax over the kept candidates (occluded → −∞), Σ A·G.
- Feature transform: W_{t,n} = MLP(12 free entries of T_{t,n} = P_t⁻¹·P_n, rotation
  row-major then translation), [32, 36], shared by the scales; literal
  G = P_out(W·[P_in(F_{t←n}); x_n]), fused G = [P_out·W_f·P_in | P_out·W_x]·[F; x_n]
  + P_out·W_f·b_in + b_out.
- Group norm eps 1e-5; GN groups 8, or min(8, C/2) in the tiny preset.

The occlusion masks can be decided in another dtype than the network's
(`geometry_dtype`): they are discrete decisions, and mvrefine takes them in f32 on the
device; with `geometry_dtype=torch.float32` the projection's f32 arithmetic follows the
kernels' order of operations, and the MLP's pose entries are rounded to f32 as mvrefine
hands them to the device. The warped values and x_n stay in the network's dtype.
"""

import json
import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

PRESETS = {"paper": (1, (96, 288)), "small": (2, (48, 144)), "tiny": (4, (48, 144))}
AGGREGATIONS = ("none", "average", "attention")
TRANSFORMS = ("off", "literal", "fused")
INPUT_CHANNELS = 8
AGGREGATION_WIDTH = 32
POINT_CHANNELS = 4
MLP_WIDTHS = (12, 128, 128, 128, AGGREGATION_WIDTH * (AGGREGATION_WIDTH + POINT_CHANNELS))
GN_EPS = 1e-5
MIN_STD = 1e-6
STAGES = ("s0", "s1", "s2", "s3", "e")


def gn_groups(preset, channels):
    return max(1, min(8, channels // 2)) if preset == "tiny" else 8


class Block(nn.Module):
    """Residual (`res`), Projection (`proj`, kernel k, stride s) or UpProjection (`up`),
    MODEL.md's "Blocks"; convs without bias, padding k/2."""

    def __init__(self, kind, cin, cout, groups, kernel=3, stride=1):
        super().__init__()
        self.kind = kind
        c1 = 4 * cout if kind == "up" else cout
        k1 = kernel if kind == "proj" else 3
        s1 = stride if kind == "proj" else 1
        self.conv1 = nn.Conv2d(cin, c1, k1, s1, k1 // 2, bias=False)
        self.gn1 = nn.GroupNorm(groups, cout, eps=GN_EPS)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.gn2 = nn.GroupNorm(groups, cout, eps=GN_EPS)
        if kind != "res":
            self.shortcut = nn.Module()
            self.shortcut.conv = nn.Conv2d(cin, c1, 1, s1, 0, bias=False)
            self.shortcut.gn = nn.GroupNorm(groups, cout, eps=GN_EPS)

    def forward(self, x):
        y = self.conv1(x)
        if self.kind == "up":
            y = F.pixel_shuffle(y, 2)
        y = self.gn2(self.conv2(F.elu(self.gn1(y))))
        if self.kind == "res":
            s = x
        else:
            s = self.shortcut.conv(x)
            if self.kind == "up":
                s = F.pixel_shuffle(s, 2)
            s = self.shortcut.gn(s)
        return F.elu(y + s)


class Stage(nn.Module):
    def __init__(self, preset, cin, cout, kernel, stride, residuals):
        super().__init__()
        g = gn_groups(preset, cout)
        self.proj = Block("proj", cin, cout, g, kernel, stride)
        self.residuals = residuals
        for r in range(1, residuals + 1):
            setattr(self, f"res{r}", Block("res", cout, cout, g))

    def forward(self, x):
        x = self.proj(x)
        for r in range(1, self.residuals + 1):
            x = getattr(self, f"res{r}")(x)
        return x


class Scorer(nn.Module):
    """conv3x3(2C→32) → ELU → conv1x1(32→32) → ELU → conv1x1(32→1), with biases."""

    def __init__(self, c):
        super().__init__()
        a = AGGREGATION_WIDTH
        self.conv1 = nn.Conv2d(2 * c, a, 3, 1, 1)
        self.conv2 = nn.Conv2d(a, a, 1)
        self.conv3 = nn.Conv2d(a, 1, 1)

    def forward(self, x):
        return self.conv3(F.elu(self.conv2(F.elu(self.conv1(x)))))


def rigid_inverse(p):
    """[..., 4, 4] world_from_camera → camera_from_world, as mvrefine's `warp::relative`."""
    r = p[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(p)
    out[..., :3, :3] = r
    out[..., :3, 3] = -(r @ p[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


class MVNet(nn.Module):
    def __init__(self, preset="tiny", aggregation="none", transform="off"):
        super().__init__()
        if preset not in PRESETS or aggregation not in AGGREGATIONS or transform not in TRANSFORMS:
            raise ValueError(f"unknown configuration {preset}/{aggregation}/{transform}")
        self.preset, self.aggregation_mode, self.transform_mode = preset, aggregation, transform
        div, self.image_size = PRESETS[preset]
        c = lambda width: width // div  # noqa: E731
        self.widths = [c(16), c(32), c(64), c(128), c(256)]
        table = [("s0", 7, 1, 1), ("s1", 3, 2, 2), ("s2", 3, 2, 2), ("s3", 3, 2, 2), ("e", 3, 2, 5)]
        self.encoder = nn.Module()
        cin = INPUT_CHANNELS
        for (name, k, s, residuals), cout in zip(table, self.widths):
            setattr(self.encoder, name, Stage(preset, cin, cout, k, s, residuals))
            cin = cout
        self.decoder = nn.Module()
        self.ups = [("u3", c(256), 3), ("u2", c(128), 2), ("u1", c(64), 1), ("u0", c(32), 0)]
        for name, cout, skip in self.ups:
            up = nn.Module()
            up.up = Block("up", cin, cout, gn_groups(preset, cout))
            setattr(self.decoder, name, up)
            cin = cout + self.widths[skip]
        self.decoder.out = nn.Module()
        g = gn_groups(preset, cin)
        self.decoder.out.res1 = Block("res", cin, cin, g)
        self.decoder.out.res2 = Block("res", cin, cin, g)
        self.decoder.out.conv = nn.Conv2d(cin, 1, 3, 1, 1)
        if aggregation == "attention":
            self.aggregation = nn.Module()
            for name, ch in zip(STAGES, self.widths):
                m = nn.Module()
                m.scorer = Scorer(ch)
                setattr(self.aggregation, name, m)
        if self.has_transform:
            self.transform = nn.Module()
            self.transform.mlp = nn.ModuleList(nn.Linear(i, o) for i, o in zip(MLP_WIDTHS[:-1], MLP_WIDTHS[1:]))
            for name, ch in zip(STAGES, self.widths):
                m = nn.Module()
                m.p_in = nn.Conv2d(ch, AGGREGATION_WIDTH, 1)
                m.p_out = nn.Conv2d(AGGREGATION_WIDTH, ch, 1)
                setattr(self.transform, name, m)
        self.geometry_dtype = None
        self.sampler = "gather"
        self.last_geometry = None

    def load_mvrefine(self, tensors):
        """Loads a checkpoint's tensors (numpy or torch) by their dotted names; extra
        `optimizer.*` entries are ignored, anything else missing or extra is an error."""
        state = {}
        for k, v in tensors.items():
            if k.startswith("optimizer."):
                continue
            state[k] = torch.as_tensor(np.asarray(v))
        own = self.state_dict()
        missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        if missing or extra:
            raise ValueError(f"checkpoint does not fit {self.config_name()}: missing {missing[:5]}, extra {extra[:5]}")
        for k, v in state.items():
            if tuple(v.shape) != tuple(own[k].shape):
                raise ValueError(f"{k}: shape {tuple(v.shape)} in the checkpoint, the model wants {tuple(own[k].shape)}")
        self.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=True)
        return self

    @property
    def has_transform(self):
        return self.aggregation_mode != "none" and self.transform_mode != "off"

    def config_name(self):
        return f"{self.preset}/{self.aggregation_mode}/{self.transform_mode}"

    def with_transform(self, transform):
        """The same weights evaluated with another transform form (literal ↔ fused), as
        `mvrefine forward --transform`."""
        if self.aggregation_mode != "none" and (self.transform_mode == "off") != (transform == "off"):
            raise ValueError(f"--transform {transform}: the weights were made with transform {self.transform_mode}")
        self.transform_mode = transform
        return self

    # ---- geometry -------------------------------------------------------------------

    def _pairs(self, b, v, k, device=None):
        """Global source index of candidate k for every global target index."""
        t = torch.arange(b * v, device=device)
        return (t // v) * v + (t % v + k) % v

    def _geometry(self, d_lq, ids, intrinsics, poses, b, v, scales):
        """Per scale, per candidate k = 1..V−1: the warp's taps, x_n and the mask, in the
        network's dtype; with another `geometry_dtype`, the masks are decided in that one."""
        levels = self._geometry_in(d_lq.dtype, d_lq, ids, intrinsics, poses, b, v, scales)
        if self.geometry_dtype is not None and self.geometry_dtype != d_lq.dtype:
            decided = self._geometry_in(self.geometry_dtype, d_lq, ids, intrinsics, poses, b, v, scales)
            for cands, other in zip(levels, decided):
                for cand, o in zip(cands, other):
                    cand["mask"] = o["mask"]
        return levels

    def _geometry_in(self, gd, d_lq, ids, intrinsics, poses, b, v, scales):
        n, h, w = d_lq.shape
        dev = d_lq.device
        poses64 = poses.to(torch.float64)
        inv = rigid_inverse(poses64)
        d_g = d_lq.to(gd)
        levels = []
        for s in range(scales):
            st = 1 << s
            factor = 1.0 / st
            hs, ws = -(-h // st), -(-w // st)
            d_s = d_g[:, ::st, ::st]
            id_s = ids[:, ::st, ::st]
            cands = []
            for k in range(1, v):
                src = self._pairs(b, v, k, dev)
                t_nt = (inv[src] @ poses64).to(gd)  # T_{n,t} = P_n⁻¹·P_t, f64 on the host, then gd
                tf = intrinsics.to(gd) * factor
                sf = intrinsics[src].to(gd) * factor
                tfx, tfy, tcx, tcy = (tf[:, i].view(n, 1, 1) for i in range(4))
                sfx, sfy, scx, scy = (sf[:, i].view(n, 1, 1) for i in range(4))
                jj = torch.arange(ws, dtype=gd, device=dev).view(1, 1, ws)
                ii = torch.arange(hs, dtype=gd, device=dev).view(1, hs, 1)
                x0 = ((jj - tcx) / tfx).expand(n, hs, ws)
                x1 = ((ii - tcy) / tfy).expand(n, hs, ws)
                x3 = d_s
                xn = []
                for r in range(4):
                    m = t_nt[:, r].view(n, 4, 1, 1)
                    xn.append(((m[:, 0] * x0 + m[:, 1] * x1) + m[:, 2]) + m[:, 3] * x3)
                front = xn[2] > 0
                z = torch.where(front, xn[2], torch.ones_like(xn[2]))
                px = torch.where(front, sfx * xn[0] / z + scx, torch.full_like(z, -1e9))
                py = torch.where(front, sfy * xn[1] / z + scy, torch.full_like(z, -1e9))
                inside = (px >= 0) & (py >= 0) & (px <= ws - 1) & (py <= hs - 1)
                fx_full = torch.clamp(torch.floor(px * st + 0.5), 0, w - 1).long()
                fy_full = torch.clamp(torch.floor(py * st + 0.5), 0, h - 1).long()
                id_n = ids[src.view(n, 1, 1), fy_full, fx_full]
                mask = (id_s != 0) & front & inside & (id_n == id_s)
                # Bilinear taps, zero outside and behind the camera.
                bx, by = torch.floor(px), torch.floor(py)
                fx, fy = px - bx, py - by
                bx, by = bx.long(), by.long()
                taps = []
                for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
                    x, y = bx + dx, by + dy
                    ok = (x >= 0) & (y >= 0) & (x < ws) & (y < hs) & front
                    idx = torch.where(ok, y.clamp(0, hs - 1) * ws + x.clamp(0, ws - 1), torch.zeros_like(x))
                    taps.append((idx.view(n, 1, hs * ws), torch.where(ok, wt, torch.zeros_like(wt)).view(n, 1, hs, ws)))
                grid = torch.stack((px / max(ws - 1, 1) * 2 - 1, py / max(hs - 1, 1) * 2 - 1), dim=-1)
                cands.append({
                    "src": src,
                    "xn": torch.stack(xn, dim=1),
                    "mask": mask.unsqueeze(1),
                    "taps": taps,
                    "grid": grid,
                    "front": front.unsqueeze(1),
                    "valid": (front & inside).unsqueeze(1),
                })
            levels.append(cands)
        return levels

    def _warp(self, f, cand):
        n, c, hs, ws = f.shape
        src = f[cand["src"]]
        if self.sampler == "grid_sample":
            g = F.grid_sample(src, cand["grid"].to(f.dtype), mode="bilinear", padding_mode="zeros", align_corners=True)
            return g * cand["front"].to(f.dtype)
        flat = src.reshape(n, c, hs * ws)
        out = None
        for idx, wt in cand["taps"]:
            v = torch.gather(flat, 2, idx.expand(n, c, hs * ws)).view(n, c, hs, ws) * wt.to(f.dtype)
            out = v if out is None else out + v
        return out

    # ---- transform ------------------------------------------------------------------

    def _filters(self, poses, b, v):
        """W_{t,n} [N, 32, 36] for each candidate k = 1..V−1 (index k−1)."""
        poses64 = poses.to(torch.float64)
        inv = rigid_inverse(poses64)
        dtype = self.decoder.out.conv.weight.dtype
        out = []
        for k in range(1, v):
            src = self._pairs(b, v, k, poses.device)
            t_tn = inv @ poses64[src]  # T_{t,n} = P_t⁻¹·P_n
            # mvrefine hands the device f32 entries; with f32 geometry they are rounded so too.
            x = torch.cat((t_tn[:, :3, :3].reshape(-1, 9), t_tn[:, :3, 3]), dim=1).to(self.geometry_dtype or dtype).to(dtype)
            for i, layer in enumerate(self.transform.mlp):
                x = layer(x)
                if i + 1 < len(self.transform.mlp):
                    x = F.elu(x)
            out.append(x.view(-1, AGGREGATION_WIDTH, AGGREGATION_WIDTH + POINT_CHANNELS))
        return out

    def _transform(self, stage, warped, xn, w):
        m = getattr(self.transform, stage)
        a = AGGREGATION_WIDTH
        w_f, w_x = w[:, :, :a], w[:, :, a:]
        if self.transform_mode == "literal":
            f = m.p_in(warped)
            y = torch.einsum("nij,njhw->nihw", w_f, f) + torch.einsum("nij,njhw->nihw", w_x, xn)
            return m.p_out(y)
        p_in, b_in = m.p_in.weight[:, :, 0, 0], m.p_in.bias  # [32, C], [32]
        p_out, b_out = m.p_out.weight[:, :, 0, 0], m.p_out.bias  # [C, 32], [C]
        m_f = p_out @ (w_f @ p_in)  # [N, C, C]
        m_x = p_out @ w_x  # [N, C, 4]
        beta = (p_out @ (w_f @ b_in.unsqueeze(-1)))[..., 0] + b_out  # [N, C]
        return torch.einsum("nij,njhw->nihw", m_f, warped) + torch.einsum("nij,njhw->nihw", m_x, xn) + beta[:, :, None, None]

    # ---- aggregation ----------------------------------------------------------------

    def _aggregate(self, s, stage, f, geometry, filters):
        cands = geometry[s]
        gs, masks = [f], []
        for k, cand in enumerate(cands):
            warped = self._warp(f, cand)
            xn = cand["xn"].to(f.dtype)
            gs.append(self._transform(stage, warped, xn, filters[k]) if self.has_transform else warped)
            masks.append(cand["mask"].to(f.dtype))
        if self.aggregation_mode == "average":
            total, count = f, 1.0
            for g, m in zip(gs[1:], masks):
                total = total + m * g
                count = count + m
            return total / count
        scorer = getattr(self.aggregation, stage).scorer
        n = f.shape[0]
        pairs = torch.cat([torch.cat((f, g), dim=1) for g in gs], dim=0)
        scores = scorer(pairs).view(len(gs), n, 1, *f.shape[2:])
        keep = torch.stack([torch.ones_like(masks[0], dtype=torch.bool)] + [m > 0 for m in masks])
        a = torch.softmax(scores.masked_fill(~keep, float("-inf")), dim=0)
        out = a[0] * gs[0]
        for k in range(1, len(gs)):
            out = out + a[k] * gs[k]
        return out

    # ---- forward --------------------------------------------------------------------

    def flat_inputs(self, features, ids, K, poses):
        """The forward's inputs over the B·V views: features [N, 8, H, W] in the model's
        dtype, ids [N, H, W] int64, intrinsics [N, 4] (fx, fy, cx, cy) f64, poses [N, 4, 4]."""
        b, v, c, h, w = features.shape
        if c != INPUT_CHANNELS or h % 16 or w % 16:
            raise ValueError(f"features {tuple(features.shape)}: expected [B, V, 8, H, W] with sides multiples of 16")
        n = b * v
        x = features.reshape(n, c, h, w).to(self.decoder.out.conv.weight.dtype)
        K = K.reshape(n, 3, 3).to(torch.float64)
        intrinsics = torch.stack((K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]), dim=1)
        return x, ids.reshape(n, h, w).to(torch.int64), intrinsics, poses.reshape(n, 4, 4)

    def forward(self, features, ids, K, poses):
        """features [B,V,8,H,W], ids [B,V,1,H,W] (integer), K [B,V,3,3], poses [B,V,4,4]
        world_from_camera → (Δ*, d*) [B,V,1,H,W] in the model's dtype."""
        b, v, c, h, w = features.shape
        x, ids, intrinsics, poses = self.flat_inputs(features, ids, K, poses)
        d_lq = x[:, 0]
        mean = d_lq.mean(dim=(1, 2), keepdim=True)
        std = torch.sqrt(((d_lq - mean) ** 2).mean(dim=(1, 2), keepdim=True)).clamp_min(MIN_STD)
        x = torch.cat(((d_lq - mean).unsqueeze(1) / std.unsqueeze(1), x[:, 1:]), dim=1)

        aggregate = self.aggregation_mode != "none" and v > 1
        geometry = self._geometry(d_lq, ids, intrinsics, poses, b, v, len(STAGES)) if aggregate else None
        filters = self._filters(poses, b, v) if aggregate and self.has_transform else None
        self.last_geometry = geometry

        skips = []
        for s, stage in enumerate(STAGES):
            x = getattr(self.encoder, stage)(x)
            skips.append(self._aggregate(s, stage, x, geometry, filters) if aggregate else x)
        y = skips.pop()
        for name, _, skip in self.ups:
            y = torch.cat((getattr(self.decoder, name).up(y), skips[skip]), dim=1)
        y = self.decoder.out.res2(self.decoder.out.res1(y))
        delta = self.decoder.out.conv(y) * std.unsqueeze(1)
        idepth = torch.relu(d_lq.unsqueeze(1) + delta)
        return delta.view(b, v, 1, h, w), idepth.view(b, v, 1, h, w)


# ---- files ---------------------------------------------------------------------------


def read_checkpoint(path):
    """(tensors by name as numpy arrays, metadata dict, config.model dict)."""
    from safetensors import safe_open

    with safe_open(path, framework="numpy") as f:
        metadata = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    config = json.loads(metadata.get("config", "null") or "null")
    if not isinstance(config, dict) or not isinstance(config.get("model"), dict):
        raise ValueError(f"{path}: metadata field `config.model` is missing: not an mvrefine model checkpoint")
    return tensors, metadata, config["model"]


def load(path, dtype=torch.float32, transform=None):
    """The model of an mvrefine checkpoint, in `dtype`; `transform` overrides the
    transform form (literal/fused) as `mvrefine forward --transform` does."""
    tensors, _, model = read_checkpoint(path)
    net = MVNet(model["preset"], model["aggregation"], model["transform"]).to(dtype)
    net.load_mvrefine(tensors)
    if transform:
        net.with_transform(transform)
    return net.eval()


def read_input(path):
    """The input file of `mvrefine forward`: (features, ids, K, poses) as torch tensors
    (f32, int64, f32, f32)."""
    from safetensors.numpy import load_file

    t = load_file(path)
    return (torch.from_numpy(t["features"]), torch.from_numpy(t["ids"].astype(np.int64)), torch.from_numpy(t["K"]), torch.from_numpy(t["poses"]))


def read_output(path):
    from safetensors.numpy import load_file

    t = load_file(path)
    return t["delta"], t["idepth"]


def wall(locations, views, height, width):
    """mvrefine's `model::sample::wall` (src/model/sample.rs) in numpy: cameras before a
    tiled wall at z = 5 m, for benchmarks (the last bits of a value may differ from the
    Rust one, where libm's and numpy's sin differ)."""
    wall_z, tile = 5.0, 0.25
    f = 0.8 * width
    k = (f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    n = locations * views
    features = np.zeros((n, INPUT_CHANNELS, height, width), np.float32)
    ids = np.zeros((n, 1, height, width), np.uint32)
    poses = np.zeros((n, 4, 4), np.float64)
    ii, jj = np.meshgrid(np.arange(height // 6, height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    mask64 = np.uint64(0xFFFFFFFFFFFFFFFF)
    for b in range(locations):
        for v in range(views):
            ay, ax = 0.04 * v - 0.05, 0.02 * ((v + b) % 3) - 0.02
            cy, sy, cx, sx = math.cos(ay), math.sin(ay), math.cos(ax), math.sin(ax)
            r = np.array([[cy, sy * sx, sy * cx], [0.0, cx, -sx], [-sy, cy * sx, cy * cx]])
            t = np.array([0.3 * v + 0.7 * b, 0.05 * (v % 2), 0.1 * v])
            p = np.eye(4)
            p[:3, :3], p[:3, 3] = r, t
            view = b * views + v
            d = np.stack(((jj - k[2]) / k[0], (ii - k[3]) / k[1], np.ones_like(ii)))
            rd = np.einsum("rc,chw->rhw", r, d)
            tt = (wall_z - t[2]) / rd[2]
            x, y = t[0] + tt * rd[0], t[1] + tt * rd[1]
            fx, fy = np.abs(np.fmod(x / tile, 1.0)), np.abs(np.fmod(y / tile, 1.0))
            rows = slice(height // 6, height)
            features[view, 0, rows] = 1.0 / tt * (1.0 + 0.02 * np.sin(3.0 * x))
            features[view, 1, rows] = 0.5 + 0.4 * np.sin(1.3 * x)
            features[view, 2, rows] = 0.5 + 0.4 * np.cos(0.7 * y + 1.0)
            features[view, 3, rows] = 0.5 + 0.3 * np.sin(x + y)
            for c in range(3):
                features[view, 4 + c, rows] = -p[2, c]
            features[view, 7, rows] = tile * tile / 2.0
            ti, tj = np.floor(x / tile).astype(np.int64).astype(np.uint64), np.floor(y / tile).astype(np.int64).astype(np.uint64)
            upper = (fx + fy > 1.0).astype(np.uint64)
            with np.errstate(over="ignore"):
                h = (ti * np.uint64(73_856_093)) ^ (tj * np.uint64(19_349_663)) ^ (upper * np.uint64(83_492_791))
                h = (h * np.uint64(0x9E3779B97F4A7C15)) & mask64
            ids[view, 0, rows] = ((h >> np.uint64(40)).astype(np.uint32)) | np.uint32(1)
            poses[view] = p
    K = np.tile(np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1]], np.float32), (n, 1, 1))
    shape = lambda a: a.reshape(locations, views, *a.shape[1:])  # noqa: E731
    return (
        torch.from_numpy(shape(features)),
        torch.from_numpy(shape(ids).astype(np.int64)),
        torch.from_numpy(shape(K)),
        torch.from_numpy(shape(poses.astype(np.float32))),
    )


def init_like_mvrefine(net, seed=0):
    """Random weights of mvrefine's kinds and scales (not its ChaCha8 stream: for timing
    only). PyTorch's default initialisation is mvrefine's (U(±1/√fan_in) for conv and
    linear weights and biases, GN γ = 1, β = 0); the MLP's last layer is then scaled by
    0.01 and its bias set to [I_32 | 0]."""
    torch.manual_seed(seed)
    dtype = net.decoder.out.conv.weight.dtype
    fresh = MVNet(net.preset, net.aggregation_mode, net.transform_mode).to(dtype)
    with torch.no_grad():
        if fresh.has_transform:
            last = fresh.transform.mlp[-1]
            last.weight.mul_(0.01)
            cols = AGGREGATION_WIDTH + POINT_CHANNELS
            e = torch.arange(last.bias.numel())
            last.bias.copy_((e % cols == e // cols).to(last.bias.dtype))
    net.load_state_dict(fresh.state_dict())
    return net
