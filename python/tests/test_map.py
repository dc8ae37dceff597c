"""mvrefine.Map: a short street streamed in through Python gives `mvrefine refine`'s
mesh of it, bit for bit; a map saved mid-street, loaded and continued gives the mesh of
one that never stopped; the mesh near a pose is the surface around it; the GIL is
released while the map works; bad calls raise and leave the map as it was (its saved
file byte for byte)."""

import os
from pathlib import Path
import subprocess
import threading
import time

import numpy as np
import pytest

import mvrefine
from conftest import RIG, WEIGHTS, embed_reference_binary


def mvrefine_binary():
    """The `mvrefine` command: MVREFINE_BIN, else the one beside the embed_reference
    binary (tools/test's cargo build leaves both in one target folder)."""
    named = os.environ.get("MVREFINE_BIN")
    if named:
        return Path(named)
    reference = embed_reference_binary()
    candidate = reference.parent.parent / "mvrefine" if reference else None
    return candidate if candidate and candidate.is_file() else None


@pytest.fixture(scope="module")
def short_street(tmp_path_factory):
    """A 7 m street, seed 1: 11 locations (tests/map.rs's)."""
    return mvrefine.synth(tmp_path_factory.mktemp("short-street"), seed=1, length=7.0)


@pytest.fixture(scope="module")
def locations(engine, short_street):
    """The street's locations as `refine` samples and renders them (the rig every
    0.65 m, clip 0.1–200 m) and corrects them (holes kept at 0): (views, corrected)."""
    renderer = mvrefine.Renderer(engine, mvrefine.Mesh.load(short_street["lq"]), near=0.1, far=200.0)
    refiner = mvrefine.Refiner(engine, WEIGHTS)
    refiner.set_fill_holes(False)
    rig = mvrefine.Rig.load(RIG)
    located = []
    for pose in mvrefine.load_trajectory(short_street["trajectory"], spacing=0.65):
        views = renderer.render(rig.cameras(pose))
        located.append((views, refiner.correct(views)))
    return located


def map_of(engine, located, **options):
    m = mvrefine.Map(engine, **options)
    for views, corrected in located:
        m.add_corrected(views, corrected)
    return m


def ply_arrays(data):
    """refine's mesh.ply (binary: float x y z, uchar r g b; uchar 3, int i j k) as
    vertices float32 (N, 3) and triangles uint32 (M, 3)."""
    header, body = data.split(b"end_header\n", 1)
    count = {l.split()[1]: int(l.split()[2]) for l in header.decode().splitlines() if l.startswith("element")}
    vertex = np.dtype([("p", "<f4", 3), ("c", "u1", 3)])
    face = np.dtype([("n", "u1"), ("i", "<i4", 3)])
    vertices = np.frombuffer(body, vertex, count["vertex"])
    faces = np.frombuffer(body, face, count["face"], offset=vertex.itemsize * count["vertex"])
    assert np.all(faces["n"] == 3) and len(body) == vertex.itemsize * count["vertex"] + face.itemsize * count["face"]
    return vertices["p"], faces["i"].astype(np.uint32)


def same_mesh(a, b):
    return all(x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
               for x, y in [(a.vertices, b.vertices), (a.colors, b.colors), (a.triangles, b.triangles)])


def test_streaming_a_street_gives_refine_s_mesh(engine, short_street, locations, tmp_path):
    binary = mvrefine_binary()
    if binary is None:
        pytest.skip("no mvrefine binary: `cargo build` (tools/test builds it), or name it in MVREFINE_BIN")
    run = tmp_path / "run"
    done = subprocess.run([str(binary), "refine", "--mesh", short_street["lq"], "--trajectory", short_street["trajectory"],
                           # the map's default options: refine's own match the voxel to the views and simplify
                           "--rig", str(RIG), "--weights", str(WEIGHTS), "--voxel", "0.02", "--simplify", "0", "--out", str(run)],
                          capture_output=True, text=True, env={**os.environ, "MVREFINE_CACHE_DIR": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    n = len(locations)
    m = map_of(engine, locations)
    stats = m.stats()
    assert (stats["locations"], stats["fused"]) == (n, n - 4), "the last 4 wait for their later neighbours"
    m.finish()
    mesh = m.mesh()
    assert isinstance(mesh, mvrefine.Mesh) and mesh.triangle_count > 10_000, mesh
    assert mesh.vertices.dtype == np.float32 and mesh.triangles.dtype == np.uint32 and mesh.colors.shape == mesh.vertices.shape
    want = (run / "mesh.ply").read_bytes()
    vertices, triangles = ply_arrays(want)
    assert vertices.tobytes() == mesh.vertices.tobytes() and np.array_equal(triangles, mesh.triangles), "the map's mesh is not refine's"
    mesh.write_ply(tmp_path / "map.ply")
    assert (tmp_path / "map.ply").read_bytes() == want
    stats = m.stats()
    assert (stats["locations"], stats["fused"]) == (n, n)
    assert stats["surface_pixels"] / 2 < stats["kept_pixels"] < stats["surface_pixels"], stats


def test_a_map_saved_loaded_and_continued_fuses_what_it_would_have_without_stopping(engine, locations, tmp_path):
    whole = map_of(engine, locations)
    whole.finish()
    want = whole.mesh()
    path = tmp_path / "map.safetensors"
    first = map_of(engine, locations[:6])
    first.save(path)
    del first
    resumed = mvrefine.Map.load(engine, path)
    stats = resumed.stats()
    assert (stats["locations"], stats["fused"], stats["device_blocks"]) == (6, 2, 0), "a loaded map holds its blocks on the host"
    assert resumed.options == whole.options == mvrefine.Map(engine).options
    for views, corrected in locations[6:]:
        resumed.add_corrected(views, corrected)
    resumed.finish()
    got = resumed.mesh()
    assert same_mesh(got, want), "the resumed map's mesh differs"
    assert resumed.stats()["surface_pixels"] == whole.stats()["surface_pixels"]

    # The mesh near a location: vertices within the radius and half a block's diagonal.
    pose = locations[len(locations) // 2][0].cameras[0].world_from_camera
    near = resumed.mesh_near(pose, 3.0)
    assert 0 < near.triangle_count < got.triangle_count / 2, (near, got)
    slack = 0.5 * np.sqrt(3) * 8 * 0.02
    assert np.linalg.norm(near.vertices - pose[:3, 3].astype(np.float32), axis=1).max() <= 3.0 + slack + 1e-4


def test_the_map_releases_the_gil_while_it_works(engine, locations):
    """A Python thread counting meanwhile runs in the middle third of each long call
    (with the GIL held it could run only at a call's edges)."""
    m = map_of(engine, locations[:-1])
    ticks, stop = [], threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())

    counter = threading.Thread(target=count)
    counter.start()
    calls = []
    try:
        # The last add fuses a location; finish fuses four; mesh marches every block.
        for call in [lambda: m.add_corrected(*locations[-1]), m.finish, m.mesh]:
            start = time.perf_counter()
            call()
            calls.append((start, time.perf_counter()))
    finally:
        stop.set()
        counter.join()
    for start, end in calls:
        third = (end - start) / 3
        assert any(start + third < t < end - third for t in ticks), f"no tick within the call's middle third ({end - start:.3f} s)"


def test_bad_calls_raise_and_leave_the_map_as_it_was(engine, locations, tmp_path):
    m = map_of(engine, locations[:6])
    path = tmp_path / "map.safetensors"
    m.save(path)
    before = path.read_bytes()
    views, corrected = locations[6]
    cameras = views.cameras
    c = cameras[1]
    scaled_pose = c.world_from_camera.copy()
    scaled_pose[0, 0] *= 2
    scaled = [cameras[0], mvrefine.Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, scaled_pose), *cameras[2:]]
    nan = corrected.copy()
    nan[2, 3, 5] = np.nan
    negative = corrected.copy()
    negative[0, 0, 7] = -0.5
    bright = views.features.copy()
    bright[1, 2, 0, 11] = 2.0
    cases = [
        (lambda: m.add(cameras, corrected[1:], views.features), mvrefine.ShapeError, r"Map.add\(\): `idepth`: .*shape \(4, 48, 144\)"),
        (lambda: m.add(cameras, corrected.astype(np.float64)), mvrefine.ShapeError, "`idepth`: expected a C-contiguous float32"),
        (lambda: m.add(cameras, corrected, views.features[:, :4]), mvrefine.ShapeError, r"`features`: .*shape \(4, 8, 48, 144\)"),
        (lambda: m.add(cameras, views.idepth), mvrefine.ShapeError, "strided"),
        (lambda: m.add([], corrected), mvrefine.InvalidArgumentError, "expected at least one"),
        (lambda: m.add(scaled, corrected, views.features), mvrefine.InvalidArgumentError, "camera 1: world_from_camera"),
        (lambda: m.add(cameras, nan), mvrefine.InvalidArgumentError, r"idepth of view 2 at pixel \(row 3, column 5\) is NaN"),
        (lambda: m.add(cameras, negative), mvrefine.InvalidArgumentError, r"idepth of view 0 at pixel \(row 0, column 7\) is -0.5"),
        (lambda: m.add(cameras, corrected, bright), mvrefine.InvalidArgumentError, r"channel 2 \(colour\) of view 1 at pixel \(row 0, column 11\) is 2"),
        (lambda: m.add_corrected(views, corrected[:, :, :100]), mvrefine.ShapeError, r"Map.add_corrected\(\): `corrected`"),
        (lambda: m.mesh_near(cameras[0].world_from_camera, -1.0), mvrefine.InvalidArgumentError, "radius must be > 0"),
        (lambda: m.mesh_near(scaled_pose, 2.0), mvrefine.InvalidArgumentError, "world_from_camera"),
        (lambda: m.mesh_near(np.eye(3), 2.0), mvrefine.ShapeError, r"Map.mesh_near\(\): `world_from_camera`"),
        (lambda: m.save(tmp_path / "no-such-folder" / "map.safetensors"), mvrefine.FileError, "no-such-folder"),
    ]
    for call, error, message in cases:
        with pytest.raises(error, match=message):
            call()
        m.save(path)
        assert path.read_bytes() == before, f"{message}: the map changed"
    for options, message in [({"voxel": 0.0}, "`voxel`"), ({"truncation": 0.01}, "`truncation`"),
                             ({"consistency_tolerance": 1.5}, "--consistency-tolerance"), ({"consistency_window": 0}, "--consistency-window")]:
        with pytest.raises(mvrefine.InvalidArgumentError, match=message):
            mvrefine.Map(engine, **options)
    with pytest.raises(TypeError, match="voxels"):
        mvrefine.Map(engine, voxels=0.05)
    (tmp_path / "text.safetensors").write_bytes(b"hello")
    for bad, message in [(tmp_path / "text.safetensors", "not a complete map file"), (tmp_path / "missing", "(?i)no such file"), (WEIGHTS, "not a map file")]:
        with pytest.raises(mvrefine.FileError, match=message) as e:
            mvrefine.Map.load(engine, bad)
        assert str(bad) in str(e.value)
    m.add_corrected(views, corrected)
    assert m.stats()["locations"] == 7
