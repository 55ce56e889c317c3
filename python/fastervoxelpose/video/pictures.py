"""Pictures of one frame (matplotlib, PNG; the Agg backend, no display needed):

* :func:`plot_bev` -- the bird's-eye root heatmap with the detected boxes and scores;
* :func:`plot_planes` -- per person the xy, xz and yz planes of its cube with the joints found;
* :func:`plot_skeletons_3d` -- the 3D skeletons in the capture space, with the cameras;
* :func:`plot_views` -- the 3D poses reprojected into every view, over the view's image or over
  its 2D detections;
* :func:`plot_coverage` -- where a rig can see: the share of each column of the capture space
  seen by two or more cameras, with the cameras; :func:`write_coverage_picture` writes it as a
  PNG (``fastervoxelpose calib check --picture``).

:func:`frame_pictures` writes all four for one inference result. With ``rerun=True`` (and the
``rerun-sdk`` package installed) the same frame's people are also logged, by track id, to a Rerun
viewer (:mod:`fastervoxelpose.video.recording`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.skeletons import get_skeleton, pose_root
from ..core.space import Space

log = logging.getLogger(__name__)

__all__ = ["plot_bev", "plot_planes", "plot_skeletons_3d", "plot_views", "plot_coverage", "write_coverage_picture",
           "frame_pictures"]

COLOURS = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:cyan", "tab:olive", "tab:pink",
           "tab:brown", "tab:gray"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def _limbs(skeleton: str) -> tuple[tuple[int, int], ...]:
    try:
        return get_skeleton(skeleton).limbs
    except ValueError:
        return ()


def plot_bev(bev: np.ndarray, space: Space, roots: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
             ax: Any = None, title: str = "bird's-eye root heatmap", truth_roots: np.ndarray | None = None) -> Any:
    """``bev`` ``(X, Y)``; ``roots`` ``(P, 3)`` mm, ``boxes`` ``(P, 2)`` width/depth mm, ``scores`` ``(P,)``;
    ``truth_roots`` ``(G, 2+)`` mm drawn as white crosses."""
    plt = _plt()
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    lo, hi = space.bounds_mm[0], space.bounds_mm[1]
    ax.imshow(np.asarray(bev).T, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="magma",
              vmin=0, vmax=max(1e-6, float(np.max(bev))))
    for k, (r, b, s) in enumerate(zip(roots, boxes, scores)):
        c = COLOURS[k % len(COLOURS)]
        ax.add_patch(Rectangle((r[0] - b[0] / 2, r[1] - b[1] / 2), b[0], b[1], fill=False, ec=c, lw=1.5))
        ax.text(r[0] - b[0] / 2, r[1] + b[1] / 2 + 60, f"{s:.2f}", color=c, fontsize=8)
    if truth_roots is not None and len(truth_roots):
        t = np.asarray(truth_roots)
        ax.plot(t[:, 0], t[:, 1], "x", color="w", ms=8, mew=2, label="ground truth")
        ax.legend(loc="lower right", fontsize=7)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
    return ax


def plot_coverage(rig: CameraRig, space: Space, counts: np.ndarray, ax: Any = None,
                  title: str = "share of each column seen by >= 2 cameras") -> Any:
    """``counts`` ``(X, Y, Z)``: cameras seeing each point of a grid over ``space``
    (:func:`fastervoxelpose.rigs.check.seen_counts`); draws the share of each column seen by >= 2
    cameras, the space's outline and each camera's centre and viewing direction from above."""
    plt = _plt()
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    lo, hi = space.bounds_mm[0], space.bounds_mm[1]
    share = (np.asarray(counts) >= 2).mean(axis=-1)
    image = ax.imshow(share.T, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="viridis", vmin=0, vmax=1)
    plt.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="k", lw=1))
    arrow = 0.08 * float(max(hi[0] - lo[0], hi[1] - lo[1]))
    for k, cam in enumerate(rig):
        (x, y, _), (dx, dy, _) = cam.centre, cam.viewing_direction
        norm = max(float(np.hypot(dx, dy)), 1e-9)
        ax.plot(x, y, "o", color="tab:red", ms=6)
        ax.arrow(x, y, arrow * dx / norm, arrow * dy / norm, color="tab:red", width=arrow * 0.04)
        ax.text(x, y + arrow * 0.3, cam.name or f"#{k}", fontsize=8, color="tab:red")
    corners = np.concatenate([np.stack([c.centre[:2] for c in rig]), lo[None, :2], hi[None, :2]])
    margin = 1.5 * arrow
    ax.set_xlim(corners[:, 0].min() - margin, corners[:, 0].max() + margin)
    ax.set_ylim(corners[:, 1].min() - margin, corners[:, 1].max() + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
    return ax


def write_coverage_picture(rig: CameraRig, space: Space, path: str | Path,
                           samples_per_axis: tuple[int, int, int] = (80, 80, 10)) -> None:
    """:func:`plot_coverage` of ``rig`` over ``space`` on a grid of ``samples_per_axis``, as a PNG."""
    from ..rigs.check import seen_counts

    counts = seen_counts(rig, space, samples_per_axis)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    plot_coverage(rig, space, counts, ax=ax)
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
    plt.close(fig)


def plot_planes(planes: np.ndarray, origins: np.ndarray, spacing_mm: float, plane_poses: np.ndarray | None,
                poses: np.ndarray, skeleton: str, fig: Any = None) -> Any:
    """``planes`` ``(P, 3, J, N, N)`` (xy, xz, yz), ``origins`` ``(P, 3)``; ``poses`` ``(P, J, 3)``
    world mm drawn on each plane (the fused joints) and ``plane_poses`` ``(P, 3, J, 2)`` (each
    plane's own estimate, as dots)."""
    plt = _plt()
    planes = np.asarray(planes)
    P = planes.shape[0]
    if fig is None:
        fig = plt.figure(figsize=(9, 3 * max(P, 1)))
    axes = fig.subplots(max(P, 1), 3, squeeze=False)
    names = [("xy", 0, 1), ("xz", 0, 2), ("yz", 1, 2)]
    limbs = _limbs(skeleton)
    N = planes.shape[-1] if P else 1
    for p in range(P):
        for q, (name, a, b) in enumerate(names):
            ax = axes[p, q]
            img = planes[p, q].max(0)  # max over joints
            lo = origins[p]
            ext = (lo[a], lo[a] + (N - 1) * spacing_mm, lo[b], lo[b] + (N - 1) * spacing_mm)
            ax.imshow(img.T, origin="lower", extent=ext, cmap="viridis", vmin=0, vmax=max(1e-6, float(img.max())))
            j = poses[p]
            for s, e in limbs:
                ax.plot([j[s, a], j[e, a]], [j[s, b], j[e, b]], "-", color="w", lw=1)
            ax.plot(j[:, a], j[:, b], "o", color=COLOURS[p % len(COLOURS)], ms=3)
            if plane_poses is not None:
                ax.plot(plane_poses[p, q, :, 0], plane_poses[p, q, :, 1], "+", color="yellow", ms=4)
            ax.set_title(f"person {p}: {name} plane", fontsize=8)
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    return fig


def plot_skeletons_3d(poses: np.ndarray, skeleton: str, space: Space | None = None, rig: CameraRig | None = None,
                      ids: Sequence[int | None] | None = None, ax: Any = None, title: str = "3D poses",
                      truth: np.ndarray | None = None) -> Any:
    """``poses`` ``(P, J, 3)`` world mm as skeletons; the space's floor box, the cameras and, when
    given, the ground truth ``truth`` ``(G, J, 3)`` as thin black skeletons."""
    plt = _plt()
    if ax is None:
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
    limbs = _limbs(skeleton)
    for p, joints in enumerate(poses):
        pid = ids[p] if ids is not None else None
        c = COLOURS[(pid if pid is not None else p) % len(COLOURS)]
        for s, e in limbs:
            ax.plot(*zip(joints[s], joints[e]), color=c, lw=2)
        ax.scatter(*joints.T, color=c, s=6)
    if truth is not None:
        for joints in truth:
            for s, e in limbs:
                ax.plot(*zip(joints[s], joints[e]), color="k", lw=0.8, ls="--")
    pts = [np.asarray(poses).reshape(-1, 3)]
    if space is not None:
        lo, hi = space.bounds_mm
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [lo[0], lo[1]]])
        ax.plot(corners[:, 0], corners[:, 1], 0, color="gray", lw=0.8)
    if rig is not None:
        centres = np.stack([c.centre for c in rig])
        ax.scatter(*centres.T, marker="^", color="k", s=20)
        for cam in rig:
            d = cam.viewing_direction * 600
            ax.plot(*zip(cam.centre, cam.centre + d), color="k", lw=0.8)
            ax.text(*cam.centre, cam.name, fontsize=6)
        pts.append(centres)
    allp = np.concatenate([p for p in pts if p.size]) if any(p.size for p in pts) else np.zeros((1, 3))
    mid, half = (allp.max(0) + allp.min(0)) / 2, max(float((allp.max(0) - allp.min(0)).max()) / 2, 1000.0)
    top = max(float(allp[:, 2].max()) + 300.0, 2000.0)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(0, top)
    ax.set_box_aspect((1.0, 1.0, top / (2 * half)))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z (mm)")
    ax.set_title(title, fontsize=9)
    return ax


def plot_views(rig: CameraRig, poses: np.ndarray, skeleton: str, images: Sequence[np.ndarray | None] | None = None,
               detections: Sequence[np.ndarray] | None = None, detection_skeleton: str | None = None,
               fig: Any = None, cols: int | None = None) -> Any:
    """The 3D ``poses`` ``(P, J, 3)`` projected into each camera (coloured skeletons), over the
    view's image (``images[v]``, HxWx3) or, without one, over its 2D detections (grey)."""
    plt = _plt()
    V = len(rig)
    cols = min(cols or (V if V <= 4 else 3), V)
    rows = (V + cols - 1) // cols
    W0, H0 = rig[0].image_size or (1000, 1000)
    if fig is None:
        fig = plt.figure(figsize=(3.2 * cols * min(1.4, W0 / H0) + 0.5, 3.2 * rows + 0.4))
    axes = fig.subplots(rows, cols, squeeze=False)
    limbs = _limbs(skeleton)
    dlimbs = _limbs(detection_skeleton) if detection_skeleton else ()
    for v, cam in enumerate(rig):
        ax = axes[v // cols, v % cols]
        W, H = cam.image_size or (1000, 1000)
        img = images[v] if images is not None else None
        if img is not None:
            ax.imshow(img)
        else:
            ax.set_facecolor("#f4f4f4")
        if detections is not None:
            for det in detections[v]:
                ok = det[:, 2] > 0
                for s, e in dlimbs:
                    if ok[s] and ok[e]:
                        ax.plot(det[[s, e], 0], det[[s, e], 1], "-", color="0.55", lw=2.5, alpha=0.7)
                ax.plot(det[ok, 0], det[ok, 1], ".", color="0.4", ms=3)
        for p, joints in enumerate(poses):
            px, valid = cam.project(joints)
            c = COLOURS[p % len(COLOURS)]
            for s, e in limbs:
                if valid[s] and valid[e]:
                    ax.plot(px[[s, e], 0], px[[s, e], 1], "-", color=c, lw=1.2)
            ax.plot(px[valid, 0], px[valid, 1], "o", color=c, ms=2)
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{cam.name or v}", fontsize=8)
        ax.tick_params(labelsize=6)
    for v in range(V, rows * cols):
        axes[v // cols, v % cols].axis("off")
    fig.tight_layout()
    return fig


def frame_pictures(model: Any, rig: CameraRig, item: Any, result: Any, out_dir: str | Path,
                   images: Sequence[np.ndarray | None] | None = None, rerun: bool = False,
                   truth: np.ndarray | None = None) -> list[Path]:
    """Writes ``frame_<n>_bev.png``, ``_planes.png``, ``_3d.png`` and ``_views.png`` for one
    inference result (``result.output`` is the model's :class:`PoseOutput`, or the
    :class:`OnnxOutput` of ``--backend onnx``, run with ``keep_planes=True``: the planes picture
    shows the planes the joint network saw; ``truth`` optional ground-truth poses for the 3D
    view). Returns the paths.

    Raises:
        ValueError: the output holds no person planes but has people to draw them for.
    """
    plt = _plt()
    from ..runtime.inference import output_array

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = model.config
    out = result.output
    valid = output_array(out.valid[0])
    keep = np.flatnonzero(valid)
    keep = keep[np.argsort(-output_array(out.scores[0])[keep])]
    roots = output_array(out.roots[0])[keep]
    boxes = output_array(out.boxes[0])[keep]
    scores = output_array(out.scores[0])[keep]
    poses = output_array(out.poses[0])[keep]
    plane_poses = output_array(out.plane_poses[0])[keep]
    stem = f"frame_{result.frame:06d}"
    paths = []

    fig, ax = plt.subplots(figsize=(5, 5))
    truth_roots = None if truth is None else pose_root(np.asarray(truth), cfg.root_joints)
    plot_bev(output_array(out.bev_heatmap[0]), cfg.space, roots, boxes, scores, ax=ax,
             title=f"frame {result.frame}: bird's-eye root heatmap, {len(keep)} detected", truth_roots=truth_roots)
    fig.tight_layout()
    paths.append(out_dir / f"{stem}_bev.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if len(keep):
        if out.person_planes is None:
            raise ValueError("result.output: holds no person planes; run the model with keep_planes=True "
                             "(run_inference(..., keep_planes=True), Pipeline(..., keep_planes=True))")
        planes = output_array(out.person_planes[0])[keep]
        origins = output_array(out.cube_origins[0])[keep]
        fig = plot_planes(planes, origins, float(out.cube_spacing_mm), plane_poses, poses, cfg.skeleton)
        paths.append(out_dir / f"{stem}_planes.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)

    # the people that left the model (verified and refined, result.people); the network's
    # detections are in the bird's-eye and plane pictures above
    people = np.stack([p.joints for p in result.people]) if result.people else np.zeros((0, cfg.num_joints, 3))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    plot_skeletons_3d(people, cfg.skeleton, cfg.space, rig, [p.id for p in result.people], ax=ax,
                      title=f"frame {result.frame}: {len(people)} people" +
                      (" (ground truth dashed)" if truth is not None else ""), truth=truth)
    paths.append(out_dir / f"{stem}_3d.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig = plot_views(rig, people, cfg.skeleton, images=images, detections=item.detections,
                     detection_skeleton=item.source_skeleton)
    over = "images" if images is not None else "2D detections (grey)"
    fig.suptitle(f"frame {result.frame}: 3D poses reprojected (colour) over the {over}", fontsize=9)
    fig.tight_layout()
    paths.append(out_dir / f"{stem}_views.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    if rerun:
        log_rerun(rig, result.frame, result.people, cfg.skeleton)
    return paths


_RECORDING: Any = None  # the spawned viewer's RerunRecording; False once rerun-sdk was found missing


def log_rerun(rig: CameraRig, frame: int, people: Sequence[Any], skeleton: str) -> bool:
    """Logs one frame's people (``id`` and ``joints``) by track id to a Rerun viewer spawned on
    first use (:class:`~fastervoxelpose.video.recording.RerunRecording`); False when ``rerun-sdk`` is
    missing."""
    global _RECORDING
    if _RECORDING is False:
        return False
    if _RECORDING is None:
        from .recording import RerunRecording
        try:
            _RECORDING = RerunRecording(rig, skeleton, spawn=True)
        except ValueError as exc:
            log.warning("%s; skipping", exc)
            _RECORDING = False
            return False
    _RECORDING.log(frame, people)
    return True
