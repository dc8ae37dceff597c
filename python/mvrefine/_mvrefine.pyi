"""Type stubs of the extension mvrefine._mvrefine (python/src/): what mvrefine re-exports."""

from os import PathLike
from pathlib import Path
from typing import ClassVar, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike[str]]
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_U32 = npt.NDArray[np.uint32]
_Floats = npt.NDArray[Union[np.float32, np.float64]]
_Indices = npt.NDArray[Union[np.uint32, np.int32, np.int64]]

__version__: str
FEATURE_CHANNELS: int
"""Feature channels of a view: d_lq, r, g, b, nx, ny, nz, area."""
DEFAULT_NEAR: float
DEFAULT_FAR: float

class Error(Exception):
    """Every failure of mvrefine; ``kind`` names it (a subclass each)."""

    kind: ClassVar[str]

class DeviceError(Error):
    """No Vulkan loader, driver or matching device (kind ``device``)."""

class MismatchError(Error):
    """Inputs that do not fit each other, e.g. views of another size than the checkpoint's (``mismatch``)."""

class OutOfMemoryError(Error):
    """What the call needs does not fit the device's memory (``out_of_memory``)."""

class FileError(Error):
    """A file that cannot be read or is not what was expected (``file``)."""

class InvalidArgumentError(Error):
    """An argument out of range or malformed (``invalid_argument``)."""

class ShapeError(Error):
    """A numpy array of the wrong dtype, shape or layout (``shape``)."""

class InternalError(Error):
    """A bug inside mvrefine: a fault no input should cause, or a panic, caught (``internal``)."""

class Engine:
    """One Vulkan device: ``Engine()`` as the command line chooses it, ``Engine("llvmpipe")`` by name or index."""

    def __init__(self, device: Optional[str] = None) -> None: ...
    @property
    def device_name(self) -> str: ...
    @property
    def driver(self) -> str: ...
    def take_validation_messages(self) -> list[str]:
        """The validation layer's messages since the last call (MVREFINE_VALIDATE=1)."""

class Mesh:
    """A triangle mesh. Arrays: vertices float32 (N, 3) (float64 rounded to float32),
    triangles uint32 (M, 3) (int32/int64 taken if none is negative), colors float32 or
    float64 (N, 3) in [0, 1] or None (grey)."""

    def __init__(self, vertices: _Floats, triangles: _Indices, colors: Optional[_Floats] = None) -> None: ...
    @staticmethod
    def load(path: _Path) -> Mesh:
        """Reads an OBJ or PLY file."""
    @property
    def warnings(self) -> list[str]:
        """What loading the file skipped, one line a kind."""
    @property
    def vertex_count(self) -> int: ...
    @property
    def triangle_count(self) -> int: ...
    @property
    def vertices(self) -> _F32: ...
    @property
    def colors(self) -> _F32: ...
    @property
    def triangles(self) -> _U32: ...
    def write_ply(self, path: _Path) -> None:
        """Binary PLY with vertex colours, written to a temporary renamed over path."""

class Camera:
    """A pinhole camera (pixels; OpenCV axes) and its pose world_from_camera (4×4, metres)."""

    def __init__(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int, world_from_camera: Optional[npt.ArrayLike] = None) -> None: ...
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def world_from_camera(self) -> _F64: ...

class Rig:
    """A rig file's named cameras (docs/rig.md)."""

    @staticmethod
    def load(path: _Path) -> Rig: ...
    @property
    def view_names(self) -> list[str]: ...
    def __len__(self) -> int: ...
    def cameras(self, world_from_pose: npt.ArrayLike) -> list[Camera]:
        """The rig's cameras at a trajectory pose (4×4 world_from_pose)."""

class Views:
    """One location's views: features float32 (V, 8, H, W), ids uint32 (V, H, W), read in place."""

    def __init__(self, cameras: Sequence[Camera], features: _F32, ids: _U32) -> None: ...
    @property
    def cameras(self) -> list[Camera]: ...
    @property
    def features(self) -> _F32: ...
    @property
    def ids(self) -> _U32: ...
    @property
    def idepth(self) -> _F32:
        """features[:, 0]: the low-quality inverse depth (a view, not contiguous)."""
    @property
    def size(self) -> tuple[int, int]:
        """(H, W)."""
    def __len__(self) -> int: ...

class Renderer:
    """A mesh on an engine's device."""

    def __init__(self, engine: Engine, mesh: Mesh, near: float = 0.1, far: float = 1000.0) -> None: ...
    @property
    def engine(self) -> Engine: ...
    def set_clip(self, near: float, far: float) -> None: ...
    def render(self, cameras: Sequence[Camera]) -> Views:
        """The views of cameras of one size, in one submission (the GIL released)."""

class Refiner:
    """A checkpoint's network on an engine's device."""

    def __init__(self, engine: Engine, checkpoint: _Path) -> None: ...
    @staticmethod
    def initialised(engine: Engine, preset: str, seed: int = 0) -> Refiner: ...
    @property
    def engine(self) -> Engine: ...
    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the views the network takes."""
    def describe(self) -> str: ...
    def set_fill_holes(self, fill: bool) -> None: ...
    def correct(self, views: Views) -> _F32:
        """Each view's corrected inverse depth, float32 (V, H, W) (the GIL released)."""

class PointCloud:
    """Views back to world points, voxel-downsampled; written as a binary PLY."""

    def __init__(self, voxel: float = 0.02) -> None: ...
    def add(self, views: Views, idepth: _F32, max_depth: Optional[float] = 6.0) -> None: ...
    def __len__(self) -> int: ...
    def points(self) -> tuple[_F32, _F32, _F32]:
        """Positions, colours, normals: float32 (N, 3) each."""
    def write_ply(self, path: _Path) -> None: ...

class Map:
    """Online fusion: refine's device TSDF with eviction and its consistency window.
    Options (refine's, by keyword, refine's defaults): voxel, truncation, max_depth,
    consistent_views, consistency_tolerance, consistency_window, free_space_views,
    fallback."""

    def __init__(
        self,
        engine: Engine,
        *,
        voxel: Optional[float] = None,
        truncation: Optional[float] = None,
        max_depth: Optional[float] = None,
        consistent_views: Optional[int] = None,
        consistency_tolerance: Optional[float] = None,
        consistency_window: Optional[int] = None,
        free_space_views: Optional[int] = None,
        fallback: Optional[bool] = None,
    ) -> None: ...
    @staticmethod
    def load(engine: Engine, path: _Path) -> Map:
        """A map save() wrote; its blocks start on the host."""
    def save(self, path: _Path) -> None: ...
    @property
    def options(self) -> dict[str, Union[float, int, bool]]:
        """The options by name, as Map() takes them."""
    def add(self, cameras: Sequence[Camera], idepth: _F32, features: Optional[_F32] = None) -> None:
        """One location: idepth float32 (V, H, W); features float32 (V, 8, H, W) or None."""
    def add_corrected(self, views: Views, corrected: _F32) -> None:
        """add() of rendered views and Refiner.correct's float32 (V, H, W)."""
    def finish(self) -> None:
        """Fuses the locations still waiting for later neighbours."""
    def mesh(self) -> Mesh:
        """The surface of everything fused so far, with vertex colours."""
    def mesh_near(self, world_from_camera: npt.ArrayLike, radius: float) -> Mesh:
        """The surface of the blocks within radius metres of the pose's camera centre."""
    def stats(self) -> dict[str, int]:
        """locations, fused, device_blocks, host_blocks, device_bytes, host_bytes, surface_pixels, kept_pixels."""

def load_trajectory(path: _Path, spacing: Optional[float] = None) -> _F64:
    """A KITTI or TUM trajectory's poses, float64 (N, 4, 4); every spacing metres if given."""

def synth(out: _Path, seed: int = 1, length: float = 30.0) -> dict[str, Path]:
    """A synthetic street written into out: paths hq, lq, trajectory."""
