#!/usr/bin/env python3
"""Times mvnet's forward (the PyTorch network of mvnet.py, CPU) on the configurations
that `mvrefine bench forward` runs, and with --mvrefine, alternates with it and prints
the rate ratios.

    python3 tools/torch-bench/bench.py [--preset paper] [--views 1,2,4,8]
        [--aggregation none,average,attention] [--transform off,fused,literal]
        [--runs 5] [--rounds 2] [--threads 2] [--sampler gather|grid_sample]
        [--mvrefine PATH_TO_MVREFINE] [--json FILE]

As `mvrefine bench forward` (src/dev/forward_bench.rs): one location of V views of
`sample::wall` at the preset's size (mvnet.wall, its numpy port), per V the baseline
(`none`) first and then every aggregation × transform, the configurations of one V
alternating run by run, the median of --runs timed runs after one warm-up, the rate
and its ratio to the baseline's rate at the same V. PyTorch runs with --threads
intra-op threads (default 2) under torch.inference_mode(), on --device (default cpu;
`cuda` synchronises after each run); the timed forward starts from the input tensors
(normalisation, geometry, the transform's filters included).

With --mvrefine BINARY, each of --rounds rounds times PyTorch and then runs
`BINARY bench forward --json` on the same configurations and --runs; the weights are
then mvrefine's own (`BINARY init --seed 0`, what the bench's `Model::init(.., 0)`
draws), and the table adds mvrefine's median, and its rate over PyTorch's
(`mvrefine/torch`), both from the medians over all rounds' runs. lavapipe's thread
count follows LP_NUM_THREADS, as usual. Without --mvrefine, PyTorch's default
initialisation (the same distributions) is used.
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
    print(f"bench.py: {e} (tools/setup --torch installs PyTorch, numpy and safetensors)", file=sys.stderr)
    sys.exit(2)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mvnet  # noqa: E402


def configurations(aggregations, transforms):
    out = [("none", "off")]
    for a in aggregations:
        if a != "none":
            out.extend((a, t) for t in transforms)
    return out


def label(a, t):
    return (a, "-" if a == "none" else t)


def make_net(preset, a, t, binary, workdir, sampler):
    if binary:
        path = os.path.join(workdir, f"w-{preset}-{a}-{t}.safetensors")
        if not os.path.exists(path):
            subprocess.run([binary, "init", "--preset", preset, "--aggregation", a, "--transform", t, "--seed", "0", "--out", path], check=True, stdout=subprocess.DEVNULL)
        net = mvnet.load(path, dtype=torch.float32)
    else:
        net = mvnet.init_like_mvrefine(mvnet.MVNet(preset, a, t), seed=0).eval()
    net.sampler = sampler
    return net


def time_torch(nets, inputs, runs, device):
    """Per net: the list of seconds of `runs` timed forwards (one warm-up each first),
    the nets alternating run by run."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    with torch.inference_mode():
        for net in nets:
            net(*inputs)
        sync()
        times = [[] for _ in nets]
        for _ in range(runs):
            for i, net in enumerate(nets):
                start = time.perf_counter()
                net(*inputs)
                sync()
                times[i].append(time.perf_counter() - start)
    return times


def write_json(path, rows):
    """Writes the table's rows as JSON where --json asks for it."""
    if path:
        with open(path, "w") as f:
            json.dump(rows, f, indent=1)
        print(f"wrote {path}")


def run_mvrefine(binary, preset, v, aggregations, transforms, runs, workdir):
    """Rows of `mvrefine bench forward --json` by (aggregation, transform label)."""
    out = os.path.join(workdir, f"mvrefine-{v}.json")
    cmd = [binary, "bench", "forward", "--preset", preset, "--views", str(v), "--aggregation", ",".join(aggregations), "--transform", ",".join(transforms), "--runs", str(runs), "--json", out]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(out) as f:
        rows = json.load(f)["rows"]
    return {(r["aggregation"], r["transform"]): r for r in rows}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper", choices=sorted(mvnet.PRESETS))
    ap.add_argument("--views", default="1,2,4,8")
    ap.add_argument("--aggregation", default="none,average,attention")
    ap.add_argument("--transform", default="off,fused,literal")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2, help="alternations with mvrefine (with --mvrefine)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sampler", choices=["gather", "grid_sample"], default="gather")
    ap.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    ap.add_argument("--mvrefine", metavar="BINARY", help="alternate with `BINARY bench forward --json` and print the ratios")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = ap.parse_args()
    views = [int(v) for v in args.views.split(",")]
    aggregations = [a.strip() for a in args.aggregation.split(",")]
    transforms = [t.strip() for t in args.transform.split(",")]
    for a in aggregations:
        if a not in mvnet.AGGREGATIONS:
            ap.error(f"--aggregation {a!r}")
    for t in transforms:
        if t not in mvnet.TRANSFORMS:
            ap.error(f"--transform {t!r}")
    if args.runs < 1 or any(v < 1 for v in views):
        ap.error("--runs and --views must be positive")

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    h, w = mvnet.PRESETS[args.preset][1]
    configs = configurations(aggregations, transforms)
    rounds = args.rounds if args.mvrefine else 1
    print(f"torch {torch.__version__} on {args.device}, {torch.get_num_threads()} threads, sampler {args.sampler}; {args.preset} preset at {h}×{w}, one location; "
          f"median of {args.runs} runs{f' × {rounds} rounds alternating with ' + args.mvrefine if args.mvrefine else ''}")
    head = f"{'V':>2} {'aggregation':<11} {'transform':<9} {'torch ms':>9} {'torch Hz':>8} {'ratio':>6}"
    if args.mvrefine:
        head += f" {'mvrefine ms':>11} {'mv Hz':>7} {'ratio':>6} {'mvrefine/torch':>14}"
    print(head)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mvnet-bench-") as workdir:
        for v in views:
            inputs = tuple(x.to(args.device) for x in mvnet.wall(1, v, h, w))
            nets = [make_net(args.preset, a, t, args.mvrefine, workdir, args.sampler).to(args.device) for a, t in configs]
            torch_times = [[] for _ in configs]
            mv_times = {label(a, t): [] for a, t in configs}
            for _ in range(rounds):
                for i, ts in enumerate(time_torch(nets, inputs, args.runs, args.device)):
                    torch_times[i].extend(ts)
                if args.mvrefine:
                    got = run_mvrefine(args.mvrefine, args.preset, v, aggregations, transforms, args.runs, workdir)
                    for key in mv_times:
                        # The JSON has medians only: one value per round.
                        mv_times[key].append(got[key]["median_ms"] / 1e3)
            base = statistics.median(torch_times[0])
            mv_base = statistics.median(mv_times[label("none", "off")]) if args.mvrefine else None
            for i, (a, t) in enumerate(configs):
                med = statistics.median(torch_times[i])
                row = {"preset": args.preset, "views": v, "aggregation": a, "transform": label(a, t)[1], "runs": len(torch_times[i]),
                       "torch_median_ms": med * 1e3, "torch_rate_hz": 1 / med, "torch_ratio_to_baseline": base / med}
                line = f"{v:>2} {a:<11} {row['transform']:<9} {med * 1e3:>9.1f} {1 / med:>8.2f} {base / med:>6.3f}"
                if args.mvrefine:
                    mv = statistics.median(mv_times[label(a, t)])
                    row.update({"mvrefine_median_ms": mv * 1e3, "mvrefine_rate_hz": 1 / mv, "mvrefine_ratio_to_baseline": mv_base / mv, "mvrefine_over_torch_rate": med / mv})
                    line += f" {mv * 1e3:>11.1f} {1 / mv:>7.2f} {mv_base / mv:>6.3f} {med / mv:>14.3f}"
                print(line, flush=True)
                rows.append(row)
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
