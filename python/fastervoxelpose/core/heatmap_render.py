"""Gaussian input heatmaps from 2D keypoints, as the reference synthesises them (docs/METHOD.md §9).

Layout: ``(V, H, W, J)`` float32, channel-last, the layout the volume core takes; use
``np.moveaxis(h, -1, 1)`` for ``(V, J, H, W)``.

Per person the Gaussian size follows the person's size in the heatmap (docs/METHOD.md §9.1): with
``b = max(bbox_w, bbox_h)`` of the person's finite joints in heatmap pixels,
``scale = 2 clip(b^2, 96^2/4, 4 * 96^2)`` and ``sigma_p = sigma sqrt(scale / 96^2)`` (so between
``sigma sqrt(0.5)`` and ``sigma sqrt(8)``). Each joint draws ``amplitude * exp(-d^2 / (2 sigma_p^2))``
on a square patch of half-width ``3 sigma_p`` centred on the integer pixel ``floor(coord)`` (the
reference's ``int(x)``); people are combined with a per-joint max and clipped to [0, 1].
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .geometry import HeatmapGeometry

_REF_SIZE = 96.0


#: The largest ``sigma`` accepted (heatmap px): a Gaussian 3 sigma wide already covers a heatmap.
MAX_SIGMA = 50.0


def person_sigmas(points: np.ndarray, sigma: float) -> np.ndarray:
    """``(P, J, 2)`` heatmap coordinates (NaN = missing) -> ``(P,)`` per-person sigma (docs/METHOD.md §9.1).
    A person with fewer than one finite joint gets the smallest sigma."""
    points = np.asarray(points, dtype=np.float64)
    finite = np.all(np.isfinite(points), axis=-1)
    lo = np.where(finite[..., None], points, np.inf).min(axis=1)
    hi = np.where(finite[..., None], points, -np.inf).max(axis=1)
    extent = np.where(finite.any(axis=1)[:, None], hi - lo, 0.0).max(axis=1)
    scale = 2.0 * np.clip(extent ** 2, _REF_SIZE ** 2 / 4, 4 * _REF_SIZE ** 2)
    return sigma * np.sqrt(scale / _REF_SIZE ** 2)


def render_view(points: np.ndarray, heatmap_size: tuple[int, int], sigma: float = 3.0,
                visible: np.ndarray | None = None, amplitude: np.ndarray | None = None,
                out: np.ndarray | None = None, subpixel: bool = False) -> np.ndarray:
    """One view: ``points`` ``(P, J, 2)`` in heatmap coordinates -> ``(H, W, J)`` float32.

    ``visible`` ``(P, J)`` selects the joints drawn (default: the finite ones); the person size
    uses every finite joint. ``amplitude`` ``(P, J)`` scales each Gaussian (e.g. the detector
    score, or the docs/METHOD.md §9.4 augmentation). ``subpixel=True`` centres the Gaussian on the exact
    coordinate instead of the reference's integer pixel. ``out`` (``(H, W, J)`` float32) is
    max-combined into and returned."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 2:
        raise ValueError(f"points: expected (P, J, 2) heatmap coordinates, got shape {points.shape}")
    if not (isinstance(sigma, (int, float)) and np.isfinite(sigma) and 0 < sigma <= MAX_SIGMA):
        raise ValueError(f"sigma: expected a Gaussian sigma in heatmap pixels in (0, {MAX_SIGMA:g}], got {sigma!r}")
    P, J, _ = points.shape
    w, h = int(heatmap_size[0]), int(heatmap_size[1])
    if out is None:
        out = np.zeros((h, w, J), dtype=np.float32)
    elif out.shape != (h, w, J) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out: expected a C-contiguous float32 {(h, w, J)}, got {out.dtype} {out.shape}")
    if P == 0:
        return out
    finite = np.all(np.isfinite(points), axis=-1)
    draw = finite if visible is None else (np.asarray(visible, dtype=bool) & finite)
    amp = np.ones((P, J)) if amplitude is None else np.asarray(amplitude, dtype=np.float64)
    if amp.shape != (P, J):
        raise ValueError(f"amplitude: expected {(P, J)}, got {amp.shape}")
    draw &= amp > 0
    sigmas = person_sigmas(points, sigma)
    flat = out.reshape(-1)  # a view of out (C-contiguous): index ((y * w) + x) * J + j
    for p in range(P):
        joints = np.flatnonzero(draw[p])
        if joints.size == 0:
            continue
        s = sigmas[p]
        r = int(3 * s)
        offsets = np.arange(-r, r + 1)
        centres = np.floor(points[p, joints]).astype(np.int64)          # (n, 2)
        xs = centres[:, :1] + offsets                                     # (n, K)
        ys = centres[:, 1:] + offsets
        if subpixel:
            frac = points[p, joints] - centres
            gx = np.exp(-((offsets[None] - frac[:, :1]) ** 2) / (2 * s * s))
            gy = np.exp(-((offsets[None] - frac[:, 1:]) ** 2) / (2 * s * s))
        else:
            g1 = np.exp(-(offsets.astype(np.float64) ** 2) / (2 * s * s))
            gx = gy = np.broadcast_to(g1, xs.shape)
        vals = (amp[p, joints, None, None] * gy[:, :, None] * gx[:, None, :]).astype(np.float32)  # (n, K, K)
        inside = ((ys >= 0) & (ys < h))[:, :, None] & ((xs >= 0) & (xs < w))[:, None, :]
        index = (ys[:, :, None] * w + xs[:, None, :]) * J + joints[:, None, None]
        # One person's joints live in distinct channels, so the indices never collide.
        index, vals = index[inside], vals[inside]
        flat[index] = np.maximum(flat[index], vals)
    np.clip(out, 0.0, 1.0, out=out)
    return out


def image_visibility(pixels: np.ndarray, geometry: HeatmapGeometry) -> np.ndarray:
    """``(..., 2)`` original-image pixels -> bool: finite, inside ``[0, W-1] x [0, H-1]`` of the
    original image and, after the image->heatmap affine, inside ``[0, w) x [0, h)`` (the reference's
    'gt' visibility, §9.2)."""
    pixels = np.asarray(pixels, dtype=np.float64)
    W, H = geometry.image_size
    w, h = geometry.heatmap_size
    hm = geometry.image_to_heatmap_points(pixels.reshape(-1, 2)).reshape(pixels.shape)
    with np.errstate(invalid="ignore"):
        return (np.all(np.isfinite(pixels), axis=-1) & (pixels[..., 0] >= 0) & (pixels[..., 0] <= W - 1)
                & (pixels[..., 1] >= 0) & (pixels[..., 1] <= H - 1) & (hm[..., 0] >= 0) & (hm[..., 0] < w)
                & (hm[..., 1] >= 0) & (hm[..., 1] < h))


def render_heatmaps(pixels: Sequence[np.ndarray], geometries: Sequence[HeatmapGeometry], sigma: float = 3.0,
                    visible: Sequence[np.ndarray | None] | None = None,
                    amplitude: Sequence[np.ndarray | None] | None = None,
                    subpixel: bool = False) -> np.ndarray:
    """All views: per view ``(P_v, J, 2)`` keypoints in **original-image pixels** (NaN = missing;
    views may hold different people counts) -> ``(V, H, W, J)`` float32.

    Each view's keypoints go through its :class:`HeatmapGeometry`; a joint is drawn when it is
    finite, ``visible`` (per view ``(P_v, J)``, default all) and inside the image and heatmap
    (:func:`image_visibility`). All views must share one heatmap size."""
    if len(pixels) != len(geometries):
        raise ValueError(f"pixels: expected one array per view ({len(geometries)}), got {len(pixels)}")
    sizes = {g.heatmap_size for g in geometries}
    if len(sizes) != 1:
        raise ValueError(f"geometries: expected one heatmap size for all views, got {sorted(sizes)}")
    w, h = sizes.pop()
    J = None
    for v, pts in enumerate(pixels):
        a = np.asarray(pts)
        if a.ndim != 3 or a.shape[-1] < 2:
            raise ValueError(f"pixels[{v}]: expected (P, J, 2), got shape {a.shape}")
        if J is None:
            J = a.shape[1]
        elif a.shape[1] != J and a.shape[0] > 0:
            raise ValueError(f"pixels[{v}]: expected {J} joints like view 0, got {a.shape[1]}")
    out = np.zeros((len(pixels), h, w, J or 0), dtype=np.float32)
    for v, (pts, geo) in enumerate(zip(pixels, geometries)):
        pts = np.asarray(pts, dtype=np.float64)[..., :2]
        if pts.shape[0] == 0:
            continue
        hm = geo.image_to_heatmap_points(pts.reshape(-1, 2)).reshape(pts.shape)
        vis = image_visibility(pts, geo)
        if visible is not None and visible[v] is not None:
            vis &= np.asarray(visible[v], dtype=bool)
        amp = None if amplitude is None else amplitude[v]
        render_view(hm, (w, h), sigma, visible=vis, amplitude=amp, out=out[v], subpixel=subpixel)
    return out
