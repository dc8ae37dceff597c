#!/usr/bin/env python3
"""Correct a trajectory's views of a mesh and fuse them into a new mesh, with the
mvrefine module (`pip install ./python` or `tools/setup --python`). Cells (`# %%`) run
one by one in an editor or notebook, or the whole script from the shell:

    correct_and_fuse.py --mesh LQ --trajectory T [--rig R] [--weights W] [--spacing 0.65]
                        [--locations N] [--voxel 0.02] [--max-depth 6] --out mesh.ply

The rig's views are rendered at a location every `--spacing` metres along the
trajectory, corrected by the network (holes kept empty, as `mvrefine refine` does
before fusing) and fused into a `mvrefine.Map` (refine's TSDF and consistency check,
one location at a time); its mesh's PLY (binary, vertex colours) opens in Open3D
(`o3d.io.read_triangle_mesh`), which reads it back here if it is installed.
"""

# %% Arguments (in a notebook: set `args` by hand instead)
import argparse
import sys
import time
from pathlib import Path

import numpy as np

import mvrefine

ROOT = Path(__file__).resolve().parents[2]
p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--mesh", required=True, help="the low-quality mesh (OBJ or PLY)")
p.add_argument("--trajectory", required=True, help="KITTI or TUM poses")
p.add_argument("--rig", default=ROOT / "rigs" / "default-48x144.toml")
p.add_argument("--weights", default=ROOT / "weights" / "tiny-street.safetensors")
p.add_argument("--spacing", type=float, default=0.65, help="metres between locations")
p.add_argument("--locations", type=int, help="only the first N locations")
p.add_argument("--voxel", type=float, default=0.02, help="metres")
p.add_argument("--max-depth", type=float, default=6.0, help="metres: farther pixels are left out")
p.add_argument("--out", required=True, help="the mesh to write (.ply)")
args = p.parse_args()

# %% The engine, the mesh on its device, the network, the rig and the locations
try:
    engine = mvrefine.Engine()
    renderer = mvrefine.Renderer(engine, mvrefine.Mesh.load(args.mesh))
    refiner = mvrefine.Refiner(engine, args.weights)
    rig = mvrefine.Rig.load(args.rig)
    fused = mvrefine.Map(engine, voxel=args.voxel, max_depth=args.max_depth)
    poses = mvrefine.load_trajectory(args.trajectory, spacing=args.spacing)[: args.locations]
except mvrefine.Error as e:
    sys.exit(f"correct_and_fuse.py: {e}")
refiner.set_fill_holes(False)  # no depth where the mesh has none, as refine fuses
print(f"{engine.device_name}: {len(poses)} locations of {len(rig)} views ({refiner.describe()})")

# %% Correct each location's views and fuse them (a location is fused once the
# map's consistency window of later ones has come, the last few at finish())
start = time.perf_counter()
for i, pose in enumerate(poses):
    views = renderer.render(rig.cameras(pose))
    idepth = refiner.correct(views)  # float32 (V, H, W), m⁻¹
    fused.add_corrected(views, idepth)
    changed = np.abs(idepth - views.idepth)[views.idepth > 0]
    print(f"location {i}: mean correction {changed.mean() if changed.size else 0:.4f} m⁻¹, {fused.stats()['fused']} fused so far")
fused.finish()
print(f"{time.perf_counter() - start:.2f} s for {len(poses)} locations")

# %% Write the PLY, and read it back with Open3D where it is installed
try:
    mesh = fused.mesh()
    mesh.write_ply(args.out)
except mvrefine.Error as e:
    sys.exit(f"correct_and_fuse.py: {e}")
print(f"wrote {args.out}: {mesh.vertex_count} vertices, {mesh.triangle_count} triangles")
try:
    import open3d as o3d
except ImportError as e:  # not installed, or a library it needs missing (libusb-1.0-0)
    print(f"open3d does not import ({e}): not read back")
else:
    back = o3d.io.read_triangle_mesh(str(args.out))
    print(f"open3d read {len(back.vertices)} vertices, {len(back.triangles)} triangles, colours {back.has_vertex_colors()}")
