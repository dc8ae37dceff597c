"""mvrefine from Python: render a mesh's views, correct their inverse depth with the
network, fuse them into a mesh (a Map) or points (docs/embedding.md, "Python").

    import numpy as np, mvrefine
    engine = mvrefine.Engine()
    renderer = mvrefine.Renderer(engine, mvrefine.Mesh.load("map.ply"))
    refiner = mvrefine.Refiner(engine, "weights/tiny-street.safetensors")
    rig = mvrefine.Rig.load("rigs/default-48x144.toml")
    views = renderer.render(rig.cameras(world_from_pose))   # features, ids: numpy
    idepth = refiner.correct(views)                         # float32 (V, H, W)
    fused = mvrefine.Map(engine, voxel=0.02)                # online fusion
    fused.add_corrected(views, idepth); fused.finish()
    fused.mesh().write_ply("fused.ply")                     # or .vertices, .triangles

Arrays are float32 (uint32 for ids), C-contiguous, and checked: a wrong dtype, shape
or layout is a ShapeError naming the argument. Every failure is a mvrefine.Error
subclass (``kind`` names it). Device work releases the GIL: threads with an engine
each run at once.
"""

from ._mvrefine import (
    DEFAULT_FAR,
    DEFAULT_NEAR,
    FEATURE_CHANNELS,
    Camera,
    DeviceError,
    Engine,
    Error,
    FileError,
    InternalError,
    InvalidArgumentError,
    Map,
    Mesh,
    MismatchError,
    OutOfMemoryError,
    PointCloud,
    Refiner,
    Renderer,
    Rig,
    ShapeError,
    Views,
    __version__,
    load_trajectory,
    synth,
)

__all__ = [
    "DEFAULT_FAR",
    "DEFAULT_NEAR",
    "FEATURE_CHANNELS",
    "Camera",
    "DeviceError",
    "Engine",
    "Error",
    "FileError",
    "InternalError",
    "InvalidArgumentError",
    "Map",
    "Mesh",
    "MismatchError",
    "OutOfMemoryError",
    "PointCloud",
    "Refiner",
    "Renderer",
    "Rig",
    "ShapeError",
    "Views",
    "__version__",
    "load_trajectory",
    "synth",
]
