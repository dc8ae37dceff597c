#!/usr/bin/env python3
"""The Python module's per-call overhead against the Rust API (docs/embedding.md,
"Python"): the rig's four views of a synthetic street rendered, then corrected by the
shipped tiny weights, timed call by call from Python (mvrefine) and from Rust
(examples/embed_reference.rs, the same calls on the same inputs), in alternating
rounds (ABBA), medians of each round's runs.

    tools/python-overhead.py --reference target/release/examples/embed_reference [--runs 21] [--rounds 4]
"""

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import mvrefine

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "weights" / "tiny-street.safetensors"
RIG = ROOT / "rigs" / "default-48x144.toml"


def median_ms(runs, call):
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def python_round(street, runs):
    """As embed_reference does: one engine, the first location, a render and two
    corrections first, then the timed calls."""
    engine = mvrefine.Engine()
    renderer = mvrefine.Renderer(engine, mvrefine.Mesh.load(street["lq"]))
    refiner = mvrefine.Refiner(engine, WEIGHTS)
    cameras = mvrefine.Rig.load(RIG).cameras(mvrefine.load_trajectory(street["trajectory"])[0])
    views = renderer.render(cameras)
    refiner.correct(views)
    refiner.correct(views)
    return median_ms(runs, lambda: renderer.render(cameras)), median_ms(runs, lambda: refiner.correct(views))


def checks_us(street, runs=2001):
    """What the module does around a call without the device: wrapping one location's
    arrays in Views (the dtype, shape and layout checks), in µs."""
    cameras = mvrefine.Rig.load(RIG).cameras(mvrefine.load_trajectory(street["trajectory"])[0])
    features, ids = np.zeros((4, 8, 48, 144), np.float32), np.zeros((4, 48, 144), np.uint32)
    return median_ms(runs, lambda: mvrefine.Views(cameras, features, ids)) * 1e3


def rust_round(reference, street, runs, out):
    command = [str(reference), "--mesh", street["lq"], "--trajectory", street["trajectory"], "--rig", str(RIG),
               "--weights", str(WEIGHTS), "--out", str(out), "--runs", str(runs)]
    printed = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    values = dict(line.split() for line in printed.splitlines())
    return float(values["render_ms"]), float(values["correct_ms"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reference", required=True, help="the embed_reference example's binary")
    p.add_argument("--runs", type=int, default=21)
    p.add_argument("--rounds", type=int, default=4, help="rounds of each side, ABBA")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        street = mvrefine.synth(Path(tmp) / "street", seed=1, length=10.0)
        rows = {"rust": [], "python": []}
        for r in range(a.rounds):
            order = ["rust", "python"] if r % 2 == 0 else ["python", "rust"]
            for side in order:
                rows[side].append(rust_round(a.reference, street, a.runs, Path(tmp) / "rust") if side == "rust" else python_round(street, a.runs))
        wrapping = checks_us(street)
    print(f"device: {mvrefine.Engine().driver}; {a.rounds} rounds of {a.runs} runs a side, ABBA")
    print("| call | Rust API ms | Python ms | overhead |")
    print("|---|---|---|---|")
    for i, call in enumerate(["render (4 views, 48×144)", "correct (4 views, tiny)"]):
        rust = statistics.median(r[i] for r in rows["rust"])
        python = statistics.median(r[i] for r in rows["python"])
        print(f"| {call} | {rust:.3f} | {python:.3f} | {python - rust:+.3f} ms ({(python / rust - 1) * 100:+.1f}%) |")
    print(f"Views() of one location's arrays (the checks alone, no device): {wrapping:.1f} µs")
    for side in ["rust", "python"]:
        print(f"{side} rounds (render, correct): " + ", ".join(f"({x:.2f}, {y:.2f})" for x, y in rows[side]))


if __name__ == "__main__":
    main()
