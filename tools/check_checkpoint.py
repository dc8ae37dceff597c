#!/usr/bin/env python3
"""Reads an mvrefine checkpoint with Python's `safetensors` package and checks it.

    python3 tools/check_checkpoint.py CHECKPOINT [NAME:DIM,DIM... ...]

Prints every tensor with its shape and dtype and the metadata (format, step, config),
and checks each NAME:SHAPE given (e.g. layer.weight:64). Exits 1 on a mismatch, 2
when numpy or safetensors is not installed (`pip install numpy safetensors`).
"""
import json
import sys

try:
    from safetensors import safe_open
except ImportError:
    print("check_checkpoint: the safetensors package is not installed", file=sys.stderr)
    sys.exit(2)


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    path = sys.argv[1]
    with safe_open(path, framework="numpy") as f:
        metadata = f.metadata() or {}
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    print(f"{path}: format {metadata.get('format')}, step {metadata.get('step')}")
    print(f"config: {json.loads(metadata.get('config', 'null'))}")
    for name, array in sorted(tensors.items()):
        print(f"  {name:<40} {str(list(array.shape)):<16} {array.dtype}")
    failures = 0
    for spec in sys.argv[2:]:
        name, _, dims = spec.partition(":")
        want = [int(d) for d in dims.split(",") if d]
        got = list(tensors[name].shape) if name in tensors else None
        if got != want or (name in tensors and str(tensors[name].dtype) != "float32"):
            print(f"MISMATCH {name}: expected float32 {want}, got {got}")
            failures += 1
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
