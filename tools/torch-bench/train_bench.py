#!/usr/bin/env python3
"""Times one training step of mvnet in PyTorch (forward, MODEL.md's loss of mvloss.py,
backward, clipping, Adam) beside `mvrefine bench train-step`, alternating, and prints
the step-time ratios.

    python3 tools/torch-bench/train_bench.py [--preset paper] [--locations 4] [--views 4]
        [--aggregation none,average,attention] [--transform fused] [--runs 3]
        [--rounds 2] [--threads 2] [--mvrefine PATH_TO_MVREFINE] [--json FILE]

As `mvrefine bench train-step` (src/dev/train_bench.rs): a batch of --locations ×
--views views of `sample::wall` (mvnet.wall), the targets d_hq = 1.01·d_lq (timing
only), per configuration one first step and then --runs timed steps, the
configurations alternating step by step. With --mvrefine BINARY the weights are
mvrefine's (`BINARY init --seed 0`), and each of --rounds rounds times PyTorch, then
runs `BINARY bench train-step --json`; the table adds mvrefine's median step and its
time over PyTorch's (`mvrefine/torch`, the issue's target is ≤ 2), and both sides'
first-step loss (the same weights and batch: they agree to rounding if the loss ports
agree).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

try:
    import torch
except ImportError as e:  # pragma: no cover
    print(f"train_bench.py: {e} (tools/setup --torch installs PyTorch, numpy and safetensors)", file=sys.stderr)
    sys.exit(2)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mvloss  # noqa: E402
import mvnet  # noqa: E402
from bench import configurations, label, make_net, write_json  # noqa: E402

TARGET_SCALE = 1.01  # src/dev/train_bench.rs: TARGET_SCALE


def run_mvrefine(binary, args, workdir):
    out = os.path.join(workdir, "mvrefine-train.json")
    cmd = [binary, "bench", "train-step", "--preset", args.preset, "--locations", str(args.locations), "--views", str(args.views),
           "--aggregation", args.aggregation, "--transform", args.transform, "--runs", str(args.runs), "--json", out]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(out) as f:
        return {(r["aggregation"], r["transform"]): r for r in json.load(f)["rows"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper", choices=sorted(mvnet.PRESETS))
    ap.add_argument("--locations", type=int, default=4)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--aggregation", default="none,average,attention")
    ap.add_argument("--transform", default="fused")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--mvrefine", metavar="BINARY")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    aggregations = [a.strip() for a in args.aggregation.split(",")]
    transforms = [t.strip() for t in args.transform.split(",")]
    if any(a not in mvnet.AGGREGATIONS for a in aggregations) or any(t not in mvnet.TRANSFORMS for t in transforms):
        ap.error("unknown --aggregation or --transform")
    if min(args.runs, args.locations, args.views, args.rounds) < 1:
        ap.error("--runs, --locations, --views and --rounds must be positive")

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    h, w = mvnet.PRESETS[args.preset][1]
    b, v = args.locations, args.views
    configs = configurations(aggregations, transforms)
    rounds = args.rounds if args.mvrefine else 1
    inputs = mvnet.wall(b, v, h, w)
    d_lq = inputs[0][:, :, 0:1].reshape(b * v, 1, h, w)
    d_hq = (TARGET_SCALE * d_lq).to(torch.float32)
    delta_target, valid = d_hq - d_lq, d_hq > 0
    print(f"torch {torch.__version__} on cpu, {torch.get_num_threads()} threads; {args.preset} preset at {h}×{w}, {b} locations × {v} views a step; "
          f"median of {args.runs} steps{f' × {rounds} rounds alternating with ' + args.mvrefine if args.mvrefine else ''}")
    head = f"{'aggregation':<11} {'transform':<9} {'torch ms':>9} {'ratio':>6} {'torch loss₁':>12}"
    if args.mvrefine:
        head += f" {'mvrefine ms':>11} {'ratio':>6} {'mv loss₁':>12} {'mvrefine/torch':>14}"
    print(head)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mvnet-train-bench-") as workdir:
        torch_times, first_loss = [[] for _ in configs], [None] * len(configs)
        mv_times, mv_loss = {label(a, t): [] for a, t in configs}, {}
        for _ in range(rounds):
            # Fresh weights and moments each round, as each mvrefine run starts from them.
            nets = [make_net(args.preset, a, t, args.mvrefine, workdir, "gather") for a, t in configs]
            opts = [mvloss.optimizer(n) for n in nets]
            for step in range(args.runs + 1):
                for i, (net, opt) in enumerate(zip(nets, opts)):
                    start = time.perf_counter()
                    total = float(mvloss.step(net, opt, inputs, delta_target, valid))
                    if step == 0:
                        first_loss[i] = total
                    else:
                        torch_times[i].append(time.perf_counter() - start)
            if args.mvrefine:
                got = run_mvrefine(args.mvrefine, args, workdir)
                for key in mv_times:
                    mv_times[key].append(got[key]["median_ms"] / 1e3)
                    mv_loss[key] = got[key]["first_loss"]
        base = statistics.median(torch_times[0])
        mv_base = statistics.median(mv_times[label("none", "off")]) if args.mvrefine else None
        for i, (a, t) in enumerate(configs):
            med = statistics.median(torch_times[i])
            row = {"preset": args.preset, "locations": b, "views": v, "aggregation": a, "transform": label(a, t)[1], "runs": len(torch_times[i]),
                   "torch_median_ms": med * 1e3, "torch_ratio_to_baseline": med / base, "torch_first_loss": first_loss[i]}
            line = f"{a:<11} {row['transform']:<9} {med * 1e3:>9.1f} {med / base:>6.3f} {first_loss[i]:>12.6g}"
            if args.mvrefine:
                mv = statistics.median(mv_times[label(a, t)])
                row.update({"mvrefine_median_ms": mv * 1e3, "mvrefine_ratio_to_baseline": mv / mv_base, "mvrefine_first_loss": mv_loss[label(a, t)],
                            "mvrefine_over_torch_time": mv / med})
                line += f" {mv * 1e3:>11.1f} {mv / mv_base:>6.3f} {mv_loss[label(a, t)]:>12.6g} {mv / med:>14.3f}"
            print(line, flush=True)
            rows.append(row)
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
