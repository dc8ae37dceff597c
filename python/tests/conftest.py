"""Fixtures of the Python module's tests: the repository's files, one engine for the
tests that need no engine of their own (its validation messages fail the test that
caused them), a synthetic street and the Rust API's arrays for it (the
examples/embed_reference.rs binary, which tools/test builds and names in
MVREFINE_EMBED_REFERENCE)."""

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import mvrefine

ROOT = Path(__file__).resolve().parents[2]
WEIGHTS = ROOT / "weights" / "tiny-street.safetensors"
RIG = ROOT / "rigs" / "default-48x144.toml"


@pytest.fixture(scope="session")
def engine():
    return mvrefine.Engine()


@pytest.fixture(autouse=True)
def no_validation_messages(request):
    """A test using the shared engine fails on any validation-layer message."""
    yield
    if "engine" in request.fixturenames:
        messages = request.getfixturevalue("engine").take_validation_messages()
        assert messages == [], messages


@pytest.fixture(scope="session")
def refiner(engine):
    return mvrefine.Refiner(engine, WEIGHTS)


@pytest.fixture(scope="session")
def street(tmp_path_factory):
    """A 10 m street, seed 1 (mvrefine synth's), as paths hq, lq, trajectory."""
    return mvrefine.synth(tmp_path_factory.mktemp("street"), seed=1, length=10.0)


@pytest.fixture(scope="session")
def location(street):
    """The rig's cameras at the street's first pose."""
    pose = mvrefine.load_trajectory(street["trajectory"])[0]
    return mvrefine.Rig.load(RIG).cameras(pose)


def embed_reference_binary():
    """The embed_reference example's binary: MVREFINE_EMBED_REFERENCE, else the one a
    `cargo build --example embed_reference` left in the target folder."""
    named = os.environ.get("MVREFINE_EMBED_REFERENCE")
    if named:
        return Path(named)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    for profile in ["debug", "release"]:
        candidate = target / profile / "examples" / "embed_reference"
        if candidate.is_file():
            return candidate
    return None


@pytest.fixture(scope="session")
def rust(street, tmp_path_factory):
    """The Rust API's arrays at the street's first location: features, ids, idepth,
    idepth-nofill, as raw bytes."""
    binary = embed_reference_binary()
    if binary is None:
        pytest.skip("no embed_reference binary: `cargo build --example embed_reference` "
                    "(tools/test builds it and sets MVREFINE_EMBED_REFERENCE)")
    out = tmp_path_factory.mktemp("rust")
    command = [str(binary), "--mesh", street["lq"], "--trajectory", street["trajectory"],
               "--rig", str(RIG), "--weights", str(WEIGHTS), "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0 and "vulkan:" not in done.stderr, done.stderr
    return {name: (out / name).read_bytes() for name in ["features.f32", "ids.u32", "idepth.f32", "idepth-nofill.f32"]}


def wall(z=5.0, dtype=np.float32):
    """A 40 m × 20 m wall at depth z, facing the cameras: vertices and triangles."""
    vertices = np.array([[-20, -10, z], [20, -10, z], [20, 10, z], [-20, 10, z]], dtype=dtype)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def cameras(n=4, width=144, height=48):
    """n cameras 10 cm apart looking along +z, of the network's size by default."""
    poses = [np.eye(4) for _ in range(n)]
    for i, p in enumerate(poses):
        p[0, 3] = 0.1 * i
    return [mvrefine.Camera(72.0, 72.0, (width - 1) / 2, (height - 1) / 2, width, height, p) for p in poses]
