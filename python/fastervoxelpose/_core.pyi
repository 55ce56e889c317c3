"""Type stubs of the compiled Rust core (``fastervoxelpose._core``). Use the typed Python API
(:class:`fastervoxelpose.VolumeBuilder`) rather than this module directly."""

from typing import final

import numpy as np
import numpy.typing as npt

__all__ = [
    "PACKED_CAMERA_LEN",
    "Cameras",
    "Heatmaps",
    "Rig",
    "SamplingTable",
    "get_num_threads",
    "heatmap_peaks",
    "keypoint_costs",
    "person_planes",
    "project_pixels",
    "project_points",
    "requested_num_threads",
    "required_table_bytes",
    "set_num_threads",
    "simd_path",
    "triangulate_points",
    "undistort_pixels",
]

PACKED_CAMERA_LEN: int

@final
class Rig:
    """Cameras ``(V, 21)`` packed as R (row-major), centre, fx fy cx cy, k1 k2 p1 p2 k3; image sizes
    ``(V, 2)`` (width, height); image->heatmap affines ``(V, 2, 3)``; heatmap (width, height)."""

    def __new__(
        cls,
        cameras: npt.NDArray[np.float64],
        image_sizes: npt.NDArray[np.int64],
        affines: npt.NDArray[np.float64],
        heatmap_size: tuple[int, int],
    ) -> Rig: ...
    @property
    def num_views(self) -> int: ...
    @property
    def heatmap_size(self) -> tuple[int, int]: ...

@final
class Heatmaps:
    """One frame's heatmaps prepared for the kernels: ``(V, H, W, J)`` if ``channel_last`` else
    ``(V, J, H, W)`` float32, C-contiguous; padded, aligned, tiny values flushed, and checked
    (finite, magnitude <= 1e30) once."""

    def __new__(
        cls,
        rig: Rig,
        heatmaps: npt.NDArray[np.float32],
        channel_last: bool,
        memory_limit_bytes: int,
    ) -> Heatmaps: ...
    @property
    def joints(self) -> int: ...
    @property
    def nbytes(self) -> int: ...

@final
class SamplingTable:
    """Per-(rig, space, aggregation) bilinear taps of every voxel in every view."""

    def __new__(
        cls,
        rig: Rig,
        space_size: tuple[float, float, float],
        space_center: tuple[float, float, float],
        voxels: tuple[int, int, int],
        aggregation: str,
        memory_limit_bytes: int,
    ) -> SamplingTable: ...
    @property
    def nbytes(self) -> int: ...
    @property
    def occupancy(self) -> float: ...
    def volume(self, heatmaps: Heatmaps) -> npt.NDArray[np.float32]: ...
    def bev(self, heatmaps: Heatmaps) -> npt.NDArray[np.float32]: ...
    def columns(self, heatmaps: Heatmaps, cells: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]: ...

def project_points(
    camera: npt.NDArray[np.float64], points: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]: ...
def person_planes(
    rig: Rig,
    heatmaps: Heatmaps,
    centres: npt.NDArray[np.float64],
    box_sizes: npt.NDArray[np.float64],
    cube_size_mm: float,
    cube_voxels: int,
    aggregation: str,
    bounds: npt.NDArray[np.float64] | None,
    memory_limit_bytes: int,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float64], float]: ...

# --- the refinement stage's kernels (one thread, GIL released; fastervoxelpose.refine) ---------
@final
class Cameras:
    """A rig's cameras ``(V, 21)`` packed as for :class:`Rig`, checked once."""

    def __new__(cls, cameras: npt.NDArray[np.float64]) -> Cameras: ...
    @property
    def num_views(self) -> int: ...

def project_pixels(
    cameras: Cameras, points: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """World points ``(N, 3)`` -> pixels ``(N, V, 2)`` with distortion and depth ``(N, V)``."""

def undistort_pixels(cameras: Cameras, pixels: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Pixels ``(N, V, 2)`` -> undistorted normalised coordinates ``(N, V, 2)``."""

def triangulate_points(
    cameras: Cameras,
    pixels: npt.NDArray[np.float64],
    weights: npt.NDArray[np.float64],
    gates: npt.NDArray[np.float64],
    steps: int,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Pixels ``(N, V, 2)``, weights and gates ``(N, V)`` -> points ``(N, 3)``, used views ``(N, V)``,
    residuals ``(N, V)`` and RMS ``(N,)`` (see ``fastervoxelpose.refine.triangulation.triangulate``)."""

def heatmap_peaks(
    heatmaps: npt.NDArray[np.float32],
    centres: npt.NDArray[np.float64],
    radii: npt.NDArray[np.int64],
    search: npt.NDArray[np.bool_],
    min_peak: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Heatmaps ``(V, H, W, J)``; per pose, view and joint ``(K, V, J)`` the window centre (heatmap
    coordinates, ``(K, V, J, 2)``), radius and whether to search -> the nearest sub-pixel peak
    ``(K, V, J, 2)`` (NaN: none), its value (0: none) and flat index in ``heatmaps`` (-1: none)."""

def keypoint_costs(
    proj: npt.NDArray[np.float64],
    front: npt.NDArray[np.bool_],
    pixels: npt.NDArray[np.float64],
    scores: npt.NDArray[np.float64],
    pairs: npt.NDArray[np.int64],
    min_joints: int,
) -> npt.NDArray[np.float64]:
    """Poses' pixels ``(K, V, J, 2)`` and in-front mask, 2D people ``(V, P, J, 2)`` and scores, flip
    pairs ``(L, 3)`` -> association costs ``(K, V, P)`` (see
    ``fastervoxelpose.refine.association.keypoint_costs``)."""

def required_table_bytes(voxels: tuple[int, int, int], num_views: int) -> int: ...
def set_num_threads(threads: int | None) -> None:
    """Threads of the kernels' pool (``None``: ``RAYON_NUM_THREADS``, else one per core);
    process-wide, inherited by forked children (each process builds its own pool)."""

def requested_num_threads() -> int | None: ...
def get_num_threads() -> int: ...

def simd_path() -> tuple[str, str]:
    """The SIMD path of the kernels on this CPU (``"avx512"``, ``"avx2"`` or ``"baseline"``) and
    why (the CPU features found or missing)."""
