"""The module against the Rust API: the same bits for the same inputs (rendered
features and ids, corrected depth with and without holes filled), meshes from arrays
as from files (Open3D's dtypes included), no copies where the layout allows, two
refiners used from two threads at once with the GIL released, and the point cloud
written as PLY."""

import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import mvrefine
from conftest import RIG, WEIGHTS, cameras, wall


def test_outputs_are_the_rust_apis_bits(engine, refiner, street, location, rust):
    views = mvrefine.Renderer(engine, mvrefine.Mesh.load(street["lq"])).render(location)
    assert views.features.shape == (4, 8, 48, 144) and views.ids.shape == (4, 48, 144)
    assert views.features.tobytes() == rust["features.f32"]
    assert views.ids.tobytes() == rust["ids.u32"]
    assert refiner.correct(views).tobytes() == rust["idepth.f32"]
    refiner.set_fill_holes(False)
    try:
        assert refiner.correct(views).tobytes() == rust["idepth-nofill.f32"]
    finally:
        refiner.set_fill_holes(True)
    # Views wrapped from arrays of one's own correct as the rendered ones do.
    own = mvrefine.Views(location, np.frombuffer(rust["features.f32"], np.float32).reshape(4, 8, 48, 144), views.ids.copy())
    assert refiner.correct(own).tobytes() == rust["idepth.f32"]


def test_the_correction_improves_the_street(engine, refiner, street, location):
    """The shipped weights at the street's first location (docs/embedding.md: iMAE
    0.0289 before, 0.0080 after through every embedding)."""
    lq = mvrefine.Renderer(engine, mvrefine.Mesh.load(street["lq"])).render(location)
    hq = mvrefine.Renderer(engine, mvrefine.Mesh.load(street["hq"])).render(location).idepth
    mask = hq > 0
    before = np.abs(lq.idepth - hq)[mask].mean()
    after = np.abs(refiner.correct(lq) - hq)[mask].mean()
    assert after < 0.85 * before, (before, after)


def test_meshes_from_arrays_render_as_from_a_file(engine, tmp_path):
    vertices, triangles = wall(5.25)
    path = tmp_path / "wall.obj"
    path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist()) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in triangles.tolist()))
    views = cameras(2)
    reference = mvrefine.Renderer(engine, mvrefine.Mesh.load(path)).render(views)
    # Open3D's dtypes: float64 vertices, int32 triangles, float64 colours; and int64.
    as_open3d = mvrefine.Mesh(vertices.astype(np.float64), triangles.astype(np.int32), np.full((4, 3), 0.5))
    for mesh in [mvrefine.Mesh(vertices, triangles), as_open3d, mvrefine.Mesh(vertices, triangles.astype(np.int64))]:
        assert mesh.vertex_count == 4 and mesh.triangle_count == 2
        np.testing.assert_array_equal(mesh.vertices, vertices)
        np.testing.assert_array_equal(mesh.triangles, triangles)
        got = mvrefine.Renderer(engine, mesh).render(views)
        assert got.features.tobytes() == reference.features.tobytes() and got.ids.tobytes() == reference.ids.tobytes()
    assert np.allclose(reference.idepth[reference.ids > 0], 1 / 5.25)


def test_arrays_are_not_copied_where_the_layout_allows(engine, refiner):
    vertices, triangles = wall()
    views = mvrefine.Renderer(engine, mvrefine.Mesh(vertices, triangles)).render(cameras(4))
    features = views.features
    # The rendered arrays are the Rust vectors themselves, handed over; the property
    # returns the same array each time, and idepth is a view of it.
    assert features.flags.c_contiguous and not features.flags.owndata
    assert views.features is features and np.shares_memory(views.idepth, features)
    own_features, own_ids = features.copy(), views.ids.copy()
    own = mvrefine.Views(views.cameras, own_features, own_ids)
    assert own.features is own_features and own.ids is own_ids
    # correct() reads them in place: a change is seen by the next call.
    first = refiner.correct(own)
    own_features[:, 0] *= 0.5
    assert not np.array_equal(refiner.correct(own), first)


def test_two_refiners_on_two_engines_run_at_once_from_two_threads(street, location):
    """Each thread's engine, renderer and refiner; every result the lone call's bits,
    and the GIL released during the device work: a Python thread counting meanwhile
    runs in the middle of each call (with the GIL held it could run only at a call's
    edges, within a switch interval)."""
    lq = mvrefine.Mesh.load(street["lq"])
    engines = [mvrefine.Engine(), mvrefine.Engine()]
    workers = [(mvrefine.Renderer(e, lq), mvrefine.Refiner(e, WEIGHTS)) for e in engines]
    views = workers[0][0].render(location)
    lone = workers[0][1].correct(views).tobytes()

    ticks, stop = [], threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())

    calls, results, errors = [], [], []

    def work(worker, renderer, refiner):
        try:
            for _ in range(2):
                start = time.perf_counter()
                result = refiner.correct(renderer.render(location))
                calls.append((worker, start, time.perf_counter()))
                results.append(result.tobytes())
        except Exception as e:  # reported below, on the test's thread
            errors.append(e)

    counter = threading.Thread(target=count)
    counter.start()
    threads = [threading.Thread(target=work, args=(i, *w)) for i, w in enumerate(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    counter.join()
    assert errors == []
    assert len(results) == 4 and all(r == lone for r in results)
    ticks = np.array(ticks)
    for _, start, end in calls:
        middle = (start + 0.3 * (end - start), end - 0.3 * (end - start))
        assert end - start > 0.02, "the call is long enough to tell"
        assert np.any((ticks > middle[0]) & (ticks < middle[1])), f"no Python ran during the middle of a {end - start:.3f} s call"
    # A call of one thread overlapped a call of the other: they ran at once.
    assert any(a[1] < b[2] and b[1] < a[2] for a in calls for b in calls if a[0] == 0 and b[0] == 1), calls
    for e in engines:
        assert e.take_validation_messages() == []


def read_ply(path):
    """A binary little-endian PLY's vertex properties (a plain parser: its header, then
    the vertex records; a mesh's faces after them are left), as a dict of name → array."""
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    lines = header.decode().splitlines()
    assert lines[0] == "ply" and "format binary_little_endian 1.0" in lines, lines
    count = next(int(l.split()[2]) for l in lines if l.startswith("element vertex"))
    sizes = {"float": "f", "float32": "f", "uchar": "B", "uint8": "B", "double": "d"}
    vertex_lines = lines[lines.index(next(l for l in lines if l.startswith("element vertex"))) + 1:]
    vertex_lines = vertex_lines[: next((i for i, l in enumerate(vertex_lines) if not l.startswith("property")), len(vertex_lines))]
    props = [(l.split()[2], sizes[l.split()[1]]) for l in vertex_lines]
    fmt = "<" + "".join(t for _, t in props)
    records = list(struct.iter_unpack(fmt, body[: count * struct.calcsize(fmt)]))
    assert len(records) == count
    return {name: np.array([r[i] for r in records]) for i, (name, _) in enumerate(props)}


def test_the_point_cloud_is_written_as_a_ply(engine, refiner, street, location, tmp_path):
    views = mvrefine.Renderer(engine, mvrefine.Mesh.load(street["lq"])).render(location)
    cloud = mvrefine.PointCloud(0.05)
    cloud.add(views, refiner.correct(views))
    positions, colors, normals = cloud.points()
    assert len(cloud) == len(positions) > 1000 and positions.shape == colors.shape == normals.shape
    assert np.all((colors >= 0) & (colors <= 1)) and np.allclose(np.linalg.norm(normals, axis=1)[np.any(normals != 0, axis=1)], 1, atol=1e-4)
    path = tmp_path / "points.ply"
    cloud.write_ply(path)
    ply = read_ply(path)
    np.testing.assert_array_equal(np.stack([ply["x"], ply["y"], ply["z"]], 1).astype(np.float32), positions)
    with pytest.raises(mvrefine.ShapeError, match=r"PointCloud.add\(\): `idepth`: .* shape \(4, 48, 144\)"):
        cloud.add(views, views.idepth)  # a strided view of the features: not C-contiguous
    with pytest.raises(mvrefine.InvalidArgumentError, match="voxel"):
        mvrefine.PointCloud(0.0)
    with pytest.raises(mvrefine.FileError):
        cloud.write_ply(tmp_path / "no-such-folder" / "points.ply")


def test_the_example_corrects_a_trajectory_and_writes_a_ply(street, tmp_path):
    """examples/python/correct_and_fuse.py on the street's first two locations: the
    mesh PLY it writes parses, holds the vertices it printed, and Open3D reads it where
    Open3D is installed."""
    out = tmp_path / "mesh.ply"
    example = Path(__file__).resolve().parents[2] / "examples" / "python" / "correct_and_fuse.py"
    done = subprocess.run([sys.executable, str(example), "--mesh", street["lq"], "--trajectory", street["trajectory"],
                           "--locations", "2", "--voxel", "0.05", "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    vertices, triangles = (int(n) for n in re.search(r"wrote .*: (\d+) vertices, (\d+) triangles", done.stdout).groups())
    assert triangles > 1000 and len(read_ply(out)["x"]) == vertices, done.stdout
    assert "location 1:" in done.stdout and "location 2:" not in done.stdout
    try:
        import open3d  # noqa: F401
    except ImportError:
        assert "open3d does not import" in done.stdout
    else:
        assert f"open3d read {vertices} vertices, {triangles} triangles, colours True" in done.stdout, done.stdout
    bad = subprocess.run([sys.executable, str(example), "--mesh", str(tmp_path / "missing.obj"), "--trajectory", street["trajectory"],
                          "--out", str(out)], capture_output=True, text=True)
    assert bad.returncode == 1 and "missing.obj" in bad.stderr, bad.stderr


def test_the_overhead_bench_prints_its_rows(rust):
    """tools/python-overhead.py at one run a round (the numbers of docs/embedding.md
    come from longer runs): its table's rows, each a number a side."""
    from conftest import embed_reference_binary

    bench = Path(__file__).resolve().parents[2] / "tools" / "python-overhead.py"
    done = subprocess.run([sys.executable, str(bench), "--reference", str(embed_reference_binary()), "--runs", "1", "--rounds", "2"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    for call in ["render (4 views, 48×144)", "correct (4 views, tiny)"]:
        assert re.search(rf"\| {re.escape(call)} \| \d+\.\d+ \| \d+\.\d+ \| [+-]\d+\.\d+ ms", done.stdout), done.stdout
    assert re.search(r"Views\(\) of one location's arrays .*: \d+\.\d µs", done.stdout), done.stdout


def test_an_open3d_mesh_goes_in_as_it_is(engine):
    """An Open3D TriangleMesh's arrays (float64 vertices and colours, int32 triangles),
    straight from np.asarray: the mesh the float32 copies make."""
    o3d = pytest.importorskip("open3d", reason="open3d does not import (pip install open3d-cpu; on Debian also libusb-1.0-0)")
    box = o3d.geometry.TriangleMesh.create_box(2.0, 1.0, 0.5)
    box.translate([-1.0, -0.5, 4.0])
    box.paint_uniform_color([0.25, 0.5, 0.75])
    vertices, triangles, colors = np.asarray(box.vertices), np.asarray(box.triangles), np.asarray(box.vertex_colors)
    assert vertices.dtype == np.float64 and triangles.dtype == np.int32
    mesh = mvrefine.Mesh(vertices, triangles, colors)
    same = mvrefine.Mesh(vertices.astype(np.float32), triangles.astype(np.uint32), colors.astype(np.float32))
    np.testing.assert_array_equal(mesh.vertices, same.vertices)
    np.testing.assert_array_equal(mesh.triangles, same.triangles)
    views = mvrefine.Renderer(engine, mesh).render(cameras(1))
    assert views.features.tobytes() == mvrefine.Renderer(engine, same).render(cameras(1)).features.tobytes()
    assert np.allclose(views.idepth[views.ids > 0], 1 / 4.0) and np.allclose(views.features[0, 1:4][:, views.ids[0] > 0].T, [0.25, 0.5, 0.75])
