#!/usr/bin/env python3
"""Writes golden cases for `kernel-test --golden DIR`, computed with NumPy alone.

    python3 tools/golden/generate.py tests/golden

Every `cases_*.py` beside this file contributes cases: a function `cases(rng)` that
yields dicts with keys name, op, params, inputs, outputs, and optionally grads (the
upstream gradient d<output> and the expected d<input>) and tol. Arrays are float32
(`<f4`) or uint32 (`<u4`), written in C order. The formats are in docs/golden.md.
"""
import importlib.util
import json
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
DEFAULT_TOL = {"rel": 1e-4, "abs": 1e-5}


def load_case_modules():
    for path in sorted(HERE.glob("cases_*.py")):
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module


def as_stored(array):
    array = np.ascontiguousarray(array)
    if array.dtype.kind == "f":
        return array.astype("<f4")
    if array.dtype.kind in "ui":
        return array.astype("<u4")
    raise ValueError(f"unsupported dtype {array.dtype}")


def write_case(out, case):
    folder = out / case["name"]
    folder.mkdir(parents=True, exist_ok=True)
    spec = {"op": case["op"], "params": case.get("params", {}), "tol": case.get("tol", DEFAULT_TOL)}
    for section in ("inputs", "outputs", "grads"):
        arrays = case.get(section)
        if not arrays:
            continue
        spec[section] = {}
        for name, array in arrays.items():
            file = f"{name}.npy"
            np.save(folder / file, as_stored(array))
            spec[section][name] = file
    (folder / "case.json").write_text(json.dumps(spec, indent=2) + "\n")


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = pathlib.Path(sys.argv[1])
    count = 0
    for module in load_case_modules():
        rng = np.random.default_rng(20261214)
        for case in module.cases(rng):
            write_case(out, case)
            count += 1
    print(f"wrote {count} cases to {out}")


if __name__ == "__main__":
    main()
