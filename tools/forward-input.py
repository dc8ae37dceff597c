#!/usr/bin/env python3
"""Writes the input of `mvrefine forward` from one location of an `mvrefine render`
dataset: python3 tools/forward-input.py DATASET LOCATION OUT.safetensors [PERTURBATION].

Needs numpy, safetensors and OpenEXR (pip install numpy safetensors OpenEXR). The
tensors: features f32 [1,V,8,H,W] (the low-quality views' channels as rendered), ids u32
[1,V,1,H,W], K f32 [1,V,3,3], poses f32 [1,V,4,4] (world_from_camera, row-major).
"""
import json
import sys

import numpy as np
import OpenEXR
from safetensors.numpy import save_file

FEATURES = ["idepth", "R", "G", "B", "normal.X", "normal.Y", "normal.Z", "area"]


def channels(path, names):
    with OpenEXR.File(path, separate_channels=True) as f:
        found = f.channels()
        return np.stack([found[n].pixels for n in names])


def main():
    if len(sys.argv) not in (4, 5):
        sys.exit(__doc__)
    root, location, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    perturbation = int(sys.argv[4]) if len(sys.argv) == 5 else 0
    index = json.load(open(f"{root}/index.json"))
    views = sorted((v for v in index["views"] if v["location"] == location and v["perturbation"] == perturbation), key=lambda v: v["view"])
    if not views:
        sys.exit(f"{root}/index.json: no views of location {location}, perturbation {perturbation}")
    features = np.stack([channels(f"{root}/{v['lq_file']}", FEATURES) for v in views]).astype(np.float32)
    ids = np.stack([channels(f"{root}/{v['lq_file']}", ["id"]) for v in views]).astype(np.uint32)
    k = np.stack([[[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1]] for i in (v["intrinsics"] for v in views)])
    poses = np.stack([np.array(v["world_from_camera"], dtype=np.float64).reshape(4, 4) for v in views])
    save_file({"features": features[None], "ids": ids[None], "K": k[None].astype(np.float32), "poses": poses[None].astype(np.float32)}, out)
    print(f"wrote {out}: {len(views)} views of {features.shape[2]}x{features.shape[3]} from location {location}")


if __name__ == "__main__":
    main()
