#!/usr/bin/env python3
"""Compares `mvrefine forward`'s output with the PyTorch network of mvnet.py.

    python3 tools/torch-bench/check.py WEIGHTS INPUT MVREFINE_OUTPUT [--transform literal|fused]
        [--dtypes f64,f32] [--geometry f32|model] [--tolerance 1e-4] [--json SUMMARY]

WEIGHTS is an mvrefine checkpoint (`mvrefine init`, or a training run's), INPUT the file
`mvrefine forward` read, MVREFINE_OUTPUT the file it wrote (`--transform` as given to it).
Runs mvnet on INPUT in each of --dtypes and compares Δ* (`delta`) and d* (`idepth`)
with mvrefine's, printing for each:

- `norm`: the normalised error max|a − b| / max|b| over the whole tensor (b = mvrefine's);
  this is the figure held to --tolerance (default 1e-4): exit 1 above it;
- `elem`: the largest per-element relative error |a − b| / (|b| + 1e-3·max|b|), the
  floor keeping the figure finite where b crosses zero (Δ* does, everywhere);
- `at`: where the largest absolute difference is, [b, v, 0, i, j].

The occlusion masks are discrete decisions that mvrefine takes in f32 on the device:
by default (`--geometry f32`) mvnet decides them in f32 with the kernels' order of
operations whatever the network's dtype (the warp's values and x_n stay in the
network's dtype), and reports how many mask pixels an f64 geometry would decide
otherwise (`mask flips`: pixels within rounding of a decision; a flip changes the
aggregation there, and so the output near it). `--geometry model` decides them in the
network's dtype.

--json writes the figures (and the co-visible pixel counts per scale) for tests.
PyTorch runs on one thread (MVNET_THREADS=N for more): OpenMP threads that spin on a
busy machine make this check several times slower.
Exit status: 0 agreement, 1 disagreement above the tolerance, 2 bad usage or a missing package.
"""

import argparse
import json
import os
import sys

try:
    import numpy as np
    import torch
except ImportError as e:  # pragma: no cover
    print(f"check.py: {e} (tools/setup --torch installs PyTorch, numpy and safetensors)", file=sys.stderr)
    sys.exit(2)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mvnet  # noqa: E402

DTYPES = {"f64": torch.float64, "f32": torch.float32}


def compare(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    diff = np.abs(got - want)
    scale = float(np.max(np.abs(want)))
    norm = float(diff.max() / scale) if scale > 0 else float(diff.max())
    elem = float(np.max(diff / (np.abs(want) + 1e-3 * scale))) if scale > 0 else float(diff.max())
    at = [int(i) for i in np.unravel_index(int(np.argmax(diff)), diff.shape)]
    return {"norm": norm, "elem": elem, "max_abs": float(diff.max()), "max_ref": scale, "at": at}


def covisible(net):
    """Co-visible target pixels (mask = 1, summed over candidates) per scale, and their share."""
    if net.last_geometry is None:
        return []
    out = []
    for cands in net.last_geometry:
        seen = sum(int(c["mask"].sum()) for c in cands)
        total = sum(c["mask"].numel() for c in cands)
        out.append({"seen": seen, "pairs_pixels": total})
    return out


def mask_flips(net, inputs, dtype):
    """Mask pixels where f32 and f64 geometry decide differently, per scale."""
    if net.aggregation_mode == "none" or inputs[0].shape[1] < 2:
        return []
    masks = {}
    for gd in (torch.float32, torch.float64):
        probe = mvnet.MVNet(net.preset, "average", "off").to(dtype)
        features, ids, K, poses = inputs
        b, v, c, h, w = features.shape
        n = b * v
        K64 = K.reshape(n, 3, 3).to(torch.float64)
        intr = torch.stack((K64[:, 0, 0], K64[:, 1, 1], K64[:, 0, 2], K64[:, 1, 2]), dim=1)
        geo = probe._geometry_in(gd, features.reshape(n, c, h, w)[:, 0].to(dtype), ids.reshape(n, h, w).to(torch.int64), intr, poses.reshape(n, 4, 4), b, v, len(mvnet.STAGES))
        masks[gd] = [[cand["mask"] for cand in cands] for cands in geo]
    return [sum(int((a != b).sum()) for a, b in zip(m32, m64)) for m32, m64 in zip(masks[torch.float32], masks[torch.float64])]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights")
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--transform", choices=["literal", "fused"], help="as given to `mvrefine forward --transform`")
    ap.add_argument("--dtypes", default="f64,f32")
    ap.add_argument("--geometry", choices=["f32", "model"], default="f32")
    ap.add_argument("--sampler", choices=["gather", "grid_sample"], default="gather", help="how mvnet samples the warp")
    ap.add_argument("--tolerance", type=float, default=1e-4)
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    try:
        dtypes = [DTYPES[d.strip()] for d in args.dtypes.split(",")]
    except KeyError:
        ap.error(f"--dtypes {args.dtypes!r}: expected f64 and/or f32")

    # One thread: this is a correctness check, and OpenMP threads that spin on a busy
    # machine make it many times slower (MVNET_THREADS overrides).
    torch.set_num_threads(int(os.environ.get("MVNET_THREADS", "1")))
    inputs = mvnet.read_input(args.input)
    want_delta, want_idepth = mvnet.read_output(args.output)
    b, v, _, h, w = inputs[0].shape
    for name, t in (("delta", want_delta), ("idepth", want_idepth)):
        if tuple(t.shape) != (b, v, 1, h, w):
            print(f"check.py: {args.output}: `{name}` has shape {list(t.shape)}, but {args.input} holds [B, V, 1, H, W] = {[b, v, 1, h, w]}: not its output", file=sys.stderr)
            sys.exit(2)
    summary = {"weights": args.weights, "input": args.input, "tolerance": args.tolerance, "runs": []}
    ok = True
    for dtype in dtypes:
        net = mvnet.load(args.weights, dtype=dtype, transform=args.transform)
        net.geometry_dtype = torch.float32 if args.geometry == "f32" else None
        net.sampler = args.sampler
        with torch.inference_mode():
            delta, idepth = net(*inputs)
        name = str(dtype).replace("torch.", "")
        run = {"dtype": name, "config": net.config_name(), "delta": compare(delta.numpy(), want_delta), "idepth": compare(idepth.numpy(), want_idepth), "covisible": covisible(net)}
        if dtype == torch.float64:
            run["mask_flips"] = mask_flips(net, inputs, dtype)
        passed = run["delta"]["norm"] <= args.tolerance and run["idepth"]["norm"] <= args.tolerance
        run["passed"] = passed
        ok &= passed
        line = f"{net.config_name()} {b}×{v} views, torch {name}: "
        line += ", ".join(f"{t} norm {run[t]['norm']:.2e} elem {run[t]['elem']:.2e} at {run[t]['at']}" for t in ("delta", "idepth"))
        if run["covisible"]:
            line += "; co-visible " + "/".join(str(c["seen"]) for c in run["covisible"])
        if "mask_flips" in run and run["mask_flips"]:
            line += "; mask flips f32↔f64 " + "/".join(map(str, run["mask_flips"]))
        print(("ok   " if passed else "FAIL ") + line)
        summary["runs"].append(run)
    summary["passed"] = ok
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
    if not ok:
        print(f"check.py: disagreement above {args.tolerance:g} (normalised max error)", file=sys.stderr)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
