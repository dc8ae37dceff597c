"""The bad calls of the C ABI's tests (tests/capi.rs) through the Python module: each
an exception of the right class with a message that says what was expected, never a
crash. numpy arrays stand in for the C ABI's buffers (a wrong shape or dtype is its
wrong length: ShapeError for MVR_ERROR_BUFFER_SIZE), None and foreign objects for its
null and foreign handles."""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import mvrefine
from conftest import RIG, ROOT, WEIGHTS, cameras, wall

CORPUS = ROOT / "tests" / "bad_inputs"


def corpus(folder, suffix):
    return sorted(p for p in (CORPUS / folder).iterdir() if p.name.endswith(suffix))


def corpus_files_that_load():
    """The corpus files whose case must succeed (valid oddities, untidy real meshes)."""
    cases = tomllib.loads((CORPUS / "cases.toml").read_text())["case"]
    return {Path(c["file"]).name for c in cases if c.get("error") == "OK" and "file" in c}


def test_the_exception_classes_carry_the_kind():
    kinds = {mvrefine.DeviceError: "device", mvrefine.MismatchError: "mismatch", mvrefine.OutOfMemoryError: "out_of_memory",
             mvrefine.FileError: "file", mvrefine.InvalidArgumentError: "invalid_argument", mvrefine.ShapeError: "shape",
             mvrefine.InternalError: "internal"}
    for cls, kind in kinds.items():
        assert issubclass(cls, mvrefine.Error) and cls.kind == kind
    with pytest.raises(mvrefine.FileError) as e:
        mvrefine.Mesh.load("/nonexistent/mesh.obj")
    assert e.value.kind == "file" and "/nonexistent/mesh.obj" in str(e.value)


def test_the_bad_input_corpus_gives_exceptions_never_a_crash(engine):
    loads = corpus_files_that_load()
    assert "face_of_200_vertices.obj" in loads
    refused = 0
    for path in corpus("obj", ".obj") + corpus("ply", ".ply"):
        if path.name in loads:
            assert mvrefine.Mesh.load(path).triangle_count > 0, path.name
            continue
        with pytest.raises((mvrefine.FileError, mvrefine.InvalidArgumentError)) as e:
            mvrefine.Mesh.load(path)
        assert path.name in str(e.value) or "bad_material.mtl" in str(e.value), str(e.value)
        refused += 1
    for path in corpus("rig", ".toml"):
        with pytest.raises(mvrefine.FileError, match=path.name):
            mvrefine.Rig.load(path)
        refused += 1
    for path in corpus("safetensors", ".safetensors"):
        with pytest.raises((mvrefine.FileError, mvrefine.InvalidArgumentError, mvrefine.MismatchError)):
            mvrefine.Refiner(engine, path)
        refused += 1
    assert refused > 20


def test_none_and_foreign_objects_are_refused(engine):
    vertices, triangles = wall()
    mesh = mvrefine.Mesh(vertices, triangles)
    for call in [lambda: mvrefine.Mesh.load(None), lambda: mvrefine.Renderer(None, mesh), lambda: mvrefine.Renderer(engine, None),
                 lambda: mvrefine.Renderer(mesh, mesh), lambda: mvrefine.Refiner(engine, None), lambda: mvrefine.Refiner(mesh, WEIGHTS)]:
        with pytest.raises(TypeError):
            call()
    with pytest.raises(mvrefine.ShapeError, match=r"Mesh\(\): `vertices`: expected a C-contiguous float32 array of shape \(N, 3\), got a NoneType"):
        mvrefine.Mesh(None, triangles)
    renderer = mvrefine.Renderer(engine, mesh)
    with pytest.raises(TypeError):
        renderer.render([None])
    with pytest.raises(TypeError):
        mvrefine.Refiner(engine, WEIGHTS).correct(None)


def test_wrong_shapes_dtypes_and_bad_arguments_are_refused(engine, refiner):
    vertices, triangles = wall()
    renderer = mvrefine.Renderer(engine, mvrefine.Mesh(vertices, triangles))
    two = cameras(2)
    views = renderer.render(two)
    assert np.any(np.abs(views.idepth[0] - 0.2) < 1e-4), "the wall at 5 m is seen"
    features, ids = views.features, views.ids

    with pytest.raises(mvrefine.ShapeError, match=r"Views\(\): `features`: expected a C-contiguous float32 array of shape \(2, 8, 48, 144\), got a float32 array of shape \(2, 8, 48, 143\)"):
        mvrefine.Views(two, features[..., :143].copy(), ids)
    with pytest.raises(mvrefine.ShapeError, match=r"`ids`: expected a C-contiguous uint32 array of shape \(2, 48, 144\), got a uint32 array of shape \(1, 48, 144\)"):
        mvrefine.Views(two, features, ids[:1].copy())
    with pytest.raises(mvrefine.ShapeError, match=r"`features`: .* got a float64 array of shape \(2, 8, 48, 144\)"):
        mvrefine.Views(two, features.astype(np.float64), ids)
    with pytest.raises(mvrefine.ShapeError, match=r"`ids`: .* got a int32 array"):
        mvrefine.Views(two, features, ids.astype(np.int32))
    with pytest.raises(mvrefine.ShapeError, match=r"`features`: .* got a strided one"):
        mvrefine.Views(two, np.asfortranarray(features), ids)
    with pytest.raises(mvrefine.InvalidArgumentError, match="at least one camera"):
        mvrefine.Views([], features, ids)
    with pytest.raises(mvrefine.InvalidArgumentError, match="no camera given: expected at least one"):
        renderer.render([])
    with pytest.raises(mvrefine.MismatchError, match="one size a call"):
        renderer.render([cameras(1)[0], cameras(1, 72, 24)[0]])
    skewed = np.eye(4)
    skewed[0, 1] = 0.5
    with pytest.raises(mvrefine.InvalidArgumentError, match="world_from_camera"):
        renderer.render([mvrefine.Camera(72, 72, 71.5, 23.5, 144, 48, skewed)])
    with pytest.raises(mvrefine.ShapeError, match=r"`world_from_camera`: .* shape \(4, 4\), got a float64 array of shape \(3, 4\)"):
        mvrefine.Camera(72, 72, 71.5, 23.5, 144, 48, np.eye(4)[:3])
    with pytest.raises(mvrefine.InvalidArgumentError, match="near < far"):
        renderer.set_clip(2.0, 1.0)

    # An array reshaped in place after it was wrapped is caught at the call.
    wrapped = mvrefine.Views(two, features.copy(), ids)
    wrapped.features.shape = (1, 16, 48, 144)
    with pytest.raises(mvrefine.ShapeError, match=r"Refiner.correct\(\): `views.features`: .* got a float32 array of shape \(1, 16, 48, 144\)"):
        refiner.correct(wrapped)
    assert refiner.image_size == (48, 144)
    assert refiner.correct(views).shape == (2, 48, 144)

    rig = mvrefine.Rig.load(RIG)
    with pytest.raises(mvrefine.ShapeError, match=r"Rig.cameras\(\): `world_from_pose`: .* got a float64 array of shape \(16,\)"):
        rig.cameras(np.eye(4).ravel())
    with pytest.raises(mvrefine.ShapeError, match="`world_from_pose`: expected a 4×4 matrix of numbers"):
        rig.cameras("not a pose")

    # Files that are not what they should be, a preset that does not exist, bad meshes.
    with pytest.raises(mvrefine.FileError, match="/nonexistent/mesh.obj"):
        mvrefine.Mesh.load("/nonexistent/mesh.obj")
    with pytest.raises(mvrefine.FileError, match="rig"):
        mvrefine.Rig.load(WEIGHTS)
    with pytest.raises(mvrefine.FileError, match="default-48x144.toml"):
        mvrefine.Refiner(engine, RIG)
    # A name that is not UTF-8 (the C ABI's MVR_ERROR_INVALID_ARGUMENT) is a path like
    # any other here: Python passes its bytes (os.fsencode), and the file is not there.
    with pytest.raises(mvrefine.FileError, match="cannot read the mesh"):
        mvrefine.Mesh.load("\udcff.obj")
    with pytest.raises(mvrefine.InvalidArgumentError, match="unknown preset"):
        mvrefine.Refiner.initialised(engine, "huge")
    with pytest.raises(mvrefine.InvalidArgumentError, match="out of range"):
        mvrefine.Mesh(np.zeros((3, 3), np.float32), np.array([[0, 1, 7]], np.uint32))
    with pytest.raises(mvrefine.InvalidArgumentError, match="not finite"):
        mvrefine.Mesh(np.array([[0, 0, np.nan]], np.float32), np.zeros((1, 3), np.uint32))
    with pytest.raises(mvrefine.InvalidArgumentError, match=r"`triangles`: index -1"):
        mvrefine.Mesh(vertices, np.array([[0, 1, -1]], np.int32))
    with pytest.raises(mvrefine.ShapeError, match=r"`triangles`: expected a C-contiguous uint32 array of shape \(M, 3\), got a uint32 array of shape \(2, 2\)"):
        mvrefine.Mesh(vertices, triangles[:, :2].copy())
    with pytest.raises(mvrefine.ShapeError, match=r"`colors`: .* shape \(4, 3\), got a float32 array of shape \(3, 3\)"):
        mvrefine.Mesh(vertices, triangles, np.zeros((3, 3), np.float32))


def test_a_checkpoint_of_another_preset_is_a_mismatch(engine):
    paper = mvrefine.Refiner.initialised(engine, "paper", 0)
    assert paper.image_size == (96, 288)
    views = mvrefine.Views(cameras(1), np.zeros((1, 8, 48, 144), np.float32), np.zeros((1, 48, 144), np.uint32))
    with pytest.raises(mvrefine.MismatchError, match="the checkpoint is of the paper preset"):
        paper.correct(views)


def test_a_device_that_cannot_be_created_is_a_device_error():
    with pytest.raises(mvrefine.DeviceError, match=r'"no-such-gpu" \(MVREFINE_DEVICE, or the embedding\'s choice\) matches no device'):
        mvrefine.Engine("no-such-gpu")
    with pytest.raises(mvrefine.DeviceError, match='"99"'):
        mvrefine.Engine("99")
    # No Vulkan driver at all: a process of its own, since the loader reads the variables once.
    child = "import mvrefine\ntry:\n    mvrefine.Engine()\nexcept mvrefine.DeviceError as e:\n    print('no driver:', e.kind, e)\n"
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json", VK_DRIVER_FILES="/nonexistent/icd.json")
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert "no driver: device" in done.stdout and "mesa-vulkan-drivers" in done.stdout, done.stdout


def test_renderers_and_refiners_outlive_their_engine_and_mesh():
    engine = mvrefine.Engine()
    vertices, triangles = wall()
    mesh = mvrefine.Mesh(vertices, triangles)
    renderer, refiner = mvrefine.Renderer(engine, mesh), mvrefine.Refiner(engine, WEIGHTS)
    del engine, mesh
    views = renderer.render(cameras(1))
    assert refiner.correct(views).shape == (1, 48, 144)
    assert renderer.engine.take_validation_messages() == []


def test_what_does_not_fit_the_device_memory_is_an_out_of_memory_error():
    """Under MVREFINE_DEVICE_MEMORY's cap (a process of its own: an engine reads it when
    made): the checkpoint's weights do not fit 1 MiB; nothing is half-made."""
    child = ("import mvrefine\nengine = mvrefine.Engine()\ntry:\n    mvrefine.Refiner(engine, %r)\n"
             "except mvrefine.OutOfMemoryError as e:\n    print('refused:', e.kind, e)\n"
             "print('validation:', engine.take_validation_messages())\n") % str(WEIGHTS)
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, env=dict(os.environ, MVREFINE_DEVICE_MEMORY="1M"))
    assert done.returncode == 0, done.stderr
    assert "refused: out_of_memory device memory:" in done.stdout and "MVREFINE_DEVICE_MEMORY=1M" in done.stdout, done.stdout
    assert "validation: []" in done.stdout, done.stdout
