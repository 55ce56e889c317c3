"""Heatmap geometry: how a view's original image maps onto its heatmap.

Heatmaps are usually computed on a resized network input (the reference letterboxes 1920x1080
frames to 960x512 and its backbone has stride 4, giving 240x128 heatmaps). A heatmap pixel
coordinate is ``A @ [u, v, 1]`` for an original-image pixel ``(u, v)``, with ``A`` the 2x3
``image_to_heatmap`` affine. Heatmap pixel ``k`` sits at coordinate ``k`` (align-corners), as in
the reference: sampling at coordinate 3.0 reads pixel 3 exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .validation import as_float_array

if TYPE_CHECKING:
    from .cameras import CameraRig

#: The output stride of the 2D backbones: a network input of W x H gives W/4 x H/4 heatmaps (every
#: reference config).
BACKBONE_STRIDE = 4


@dataclass(frozen=True)
class HeatmapGeometry:
    """One view's original image size ``(W, H)``, heatmap size ``(w, h)`` and 2x3 image->heatmap
    affine."""

    image_size: tuple[int, int]
    heatmap_size: tuple[int, int]
    image_to_heatmap: np.ndarray

    def __post_init__(self) -> None:
        for name in ("image_size", "heatmap_size"):
            minimum = 2 if name == "heatmap_size" else 1
            try:
                size = tuple(int(v) for v in getattr(self, name))
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"{name}: expected (width, height) >= {minimum}, got {getattr(self, name)!r}") from None
            if len(size) != 2 or min(size) < minimum:
                raise ValueError(f"{name}: expected (width, height) >= {minimum}, got {getattr(self, name)}")
            object.__setattr__(self, name, size)
        affine = as_float_array(self.image_to_heatmap, "image_to_heatmap", (2, 3))
        affine.setflags(write=False)
        object.__setattr__(self, "image_to_heatmap", affine)

    @classmethod
    def letterbox(cls, image_size: tuple[int, int], input_size: tuple[int, int] | None = None,
                  heatmap_size: tuple[int, int] | None = None, stride: int = BACKBONE_STRIDE) -> "HeatmapGeometry":
        """The reference's resize: the image is scaled uniformly to fit ``input_size`` with its
        centre on the input's centre (padding bars on the short side), then the network maps
        input pixels to heatmap pixels by the factor ``heatmap_size / input_size`` (1/4 in every
        reference config), with no half-pixel shift.

        Args:
            image_size: the original image ``(W, H)``.
            input_size: the network input ``(W, H)``; default ``heatmap_size x stride``.
            heatmap_size: the heatmap ``(w, h)``; default ``input_size / stride``.
            stride: the backbone's output stride, for the size not given.

        Raises:
            ValueError: neither ``input_size`` nor ``heatmap_size`` is given.
        """
        if input_size is None and heatmap_size is None:
            raise ValueError("input_size, heatmap_size: expected at least one of them, got neither")
        if input_size is None:
            input_size = (int(heatmap_size[0]) * stride, int(heatmap_size[1]) * stride)  # type: ignore[index]
        if heatmap_size is None:
            heatmap_size = (int(input_size[0]) // stride, int(input_size[1]) // stride)
        (W, H), (Wi, Hi), (Wh, Hh) = image_size, input_size, heatmap_size
        s = min(Wi / W, Hi / H)
        to_input = np.array([[s, 0.0, (Wi - s * W) / 2], [0.0, s, (Hi - s * H) / 2]])
        to_heatmap = np.diag([Wh / Wi, Hh / Hi]) @ to_input
        return cls(image_size, heatmap_size, to_heatmap)

    def for_rig(self, rig: "CameraRig") -> "HeatmapGeometry":
        """This geometry's heatmaps for the images of ``rig``: the same geometry when the image
        size is this one's, else the rig's images letterboxed into ``heatmap_size x`` the backbone
        stride (:meth:`letterbox`).

        Raises:
            ValueError: a camera of ``rig`` has no image size, or the cameras' sizes differ.
        """
        sizes = set(rig.image_sizes)
        if None in sizes:
            raise ValueError("rig: every camera needs an image size to place its detections in the heatmaps")
        if len(sizes) != 1:
            raise ValueError(f"rig: the cameras have different image sizes {sorted(sizes, key=str)}; "
                             "one size per rig is supported")
        size = sizes.pop()
        assert size is not None
        if tuple(size) == tuple(self.image_size):
            return self
        return HeatmapGeometry.letterbox(size, heatmap_size=self.heatmap_size)

    @classmethod
    def resize(cls, image_size: tuple[int, int], heatmap_size: tuple[int, int]) -> "HeatmapGeometry":
        """Heatmaps computed on the whole image resized to ``heatmap_size`` (per-axis scale)."""
        (W, H), (Wh, Hh) = image_size, heatmap_size
        return cls(image_size, heatmap_size, np.array([[Wh / W, 0.0, 0.0], [0.0, Hh / H, 0.0]]))

    def image_to_heatmap_points(self, pixels: np.ndarray) -> np.ndarray:
        """Original-image pixels ``(N, 2)`` -> heatmap coordinates ``(N, 2)``."""
        pixels = np.asarray(pixels, dtype=np.float64)
        return pixels @ self.image_to_heatmap[:, :2].T + self.image_to_heatmap[:, 2]

    def image_mask(self) -> np.ndarray:
        """``(h, w)`` float32: 1 at the heatmap pixels that lie on the image, 0 on the letterbox
        padding (where a heatmap holds no evidence)."""
        w, h = self.heatmap_size
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h), indexing="xy"), -1).reshape(-1, 2)
        pixels = self.heatmap_to_image_points(grid)
        W, H = self.image_size
        inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < W) & (pixels[:, 1] >= 0) & (pixels[:, 1] < H)
        return inside.reshape(h, w).astype(np.float32)

    def heatmap_to_image_points(self, coords: np.ndarray) -> np.ndarray:
        """Heatmap coordinates ``(N, 2)`` -> original-image pixels ``(N, 2)``."""
        A = self.image_to_heatmap
        return (np.asarray(coords, dtype=np.float64) - A[:, 2]) @ np.linalg.inv(A[:, :2]).T
