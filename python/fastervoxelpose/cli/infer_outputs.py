"""``fastervoxelpose infer``'s video input and its outputs beyond the JSONL (docs/EXPORTS.md).

* ``--videos DIR`` (:mod:`fastervoxelpose.video`): one video or image folder per camera, detected
  with rtmlib (``--detector``, ``--detector-model``), then the keypoint path;
* ``--smooth``: a One-Euro filter per track id on the stream (the JSONL, ``--npz``, ``--overlay``,
  ``--rrd``), frame by frame;
* ``--export trc c3d bvh csv``: the tracks, zero-phase Butterworth filtered (default; from the
  unsmoothed joints, so never filtered twice), written when the run ends;
* ``--overlay DIR``: an mp4 per camera with the reprojected skeletons by track id;
* ``--rrd FILE`` / ``--rerun``: a Rerun recording (file / viewer) of the cameras, images and
  skeletons by track id.

:func:`add_arguments` adds the options; :class:`StreamOutputs` does the work per result.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.cameras import CameraRig
from ..exports import FORMATS, export
from ..tracking.smoothing import ButterworthConfig, OneEuroConfig, OnlineSmoother
from ..tracking.trajectories import collect_trajectories

__all__ = ["add_arguments", "open_video_frames", "StreamOutputs"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser, sources: Any) -> None:
    """The video source (into the mutually exclusive ``sources`` group) and the output options."""
    from ..video.detector import DETECTOR_KINDS, DETECTOR_MODES

    sources.add_argument("--videos", metavar="DIR", help="one video file or image folder per camera (named after the "
                         "cameras, or in rig order), 2D detection through rtmlib (pip install 'fastervoxelpose[detect]')")
    parser.add_argument("--video-offsets", nargs="+", type=int, metavar="N", help="with --videos: per camera (rig "
                        "order) the frame that goes with frame 0 of the output (default: all 0)")
    parser.add_argument("--detector", default="rtmo", choices=DETECTOR_KINDS, help="with --videos: rtmlib's RTMO "
                        "(one stage, COCO-17; default) or YOLOX + RTMPose (HALPE_26, Pose2Sim's default)")
    parser.add_argument("--detector-model", metavar="FILE.onnx", help="a local pose ONNX model (RTMO, or RTMPose for "
                        "--detector rtmpose); without it rtmlib downloads its model once")
    parser.add_argument("--person-model", metavar="FILE.onnx", help="with --detector rtmpose: a local YOLOX person "
                        "detector ONNX")
    parser.add_argument("--detector-mode", default="balanced", choices=DETECTOR_MODES,
                        help="size of rtmlib's downloaded models (default: %(default)s)")
    parser.add_argument("--fps", type=float, help="frame rate for --smooth, --export and --overlay (default: the "
                        "videos'; required for other inputs)")
    parser.add_argument("--smooth", action="store_true", help="One-Euro filter per track id on the streamed poses "
                        "(JSONL, --npz, --overlay, --rrd)")
    parser.add_argument("--export", nargs="+", choices=sorted(FORMATS), metavar="FORMAT",
                        help=f"also write the tracks as {'/'.join(sorted(FORMATS))} when the run ends (one subject "
                             "per track id; Butterworth filtered)")
    parser.add_argument("--export-stem", metavar="PATH", help="exports go to PATH.c3d, PATH_P<id>.trc, ... "
                        "(default: --out without its suffix)")
    parser.add_argument("--export-filter", default="butterworth", choices=("butterworth", "none"),
                        help="filter of the exports (default: zero-phase Butterworth, as Pose2Sim)")
    parser.add_argument("--cutoff", type=float, default=6.0, help="Butterworth cut-off, Hz (default: %(default)s)")
    parser.add_argument("--filter-order", type=int, default=4, help="Butterworth zero-phase order (default: "
                        "%(default)s)")
    parser.add_argument("--max-gap", type=int, default=10, help="longest gap (frames) that smoothing bridges inside "
                        "a track; longer gaps split it (default: %(default)s)")
    parser.add_argument("--export-min-frames", type=int, default=1, help="export only tracks of at least this many "
                        "frames (default: %(default)s)")
    parser.add_argument("--overlay", metavar="DIR", help="with --videos: an mp4 per camera with the reprojected "
                        "skeletons coloured by track id")
    parser.add_argument("--overlay-scale", type=float, default=0.5, help="size of the overlay videos relative to "
                        "the input (default: %(default)s)")
    parser.add_argument("--rrd", metavar="FILE.rrd", help="a Rerun recording: cameras, images (with --videos) and "
                        "3D skeletons by track id (pip install rerun-sdk)")


def open_video_frames(args: argparse.Namespace, rig: CameraRig, model: Any, geometry: Any,
                      window: dict[str, Any]) -> tuple[int, Any, float | None]:
    """(frame count, frames, the videos' frame rate) of ``--videos``."""
    from ..video.detector import PoseDetector
    from ..video.frames import detected_frames
    from ..video.reader import open_cameras

    cameras = open_cameras(args.videos, rig, args.video_offsets)
    detector = PoseDetector(args.detector, args.detector_model, args.person_model, args.detector_mode,
                            args.device if str(args.device).startswith("cuda") else "cpu")
    print(f"videos: {len(cameras)} synchronised frames from {[s.path.name for s in cameras.sources]}"
          f"{f' at {cameras.fps:g} fps' if cameras.fps else ''}; detector {args.detector} ({detector.source}, "
          f"{detector.skeleton})")
    keep = bool(args.overlay or args.rrd or args.rerun or args.pictures)  # the images drawn on
    count, frames = detected_frames(cameras, model, detector, geometry, sigma=args.sigma,
                                    min_score=args.keypoint_min_score, keep_images=keep, **window)
    return count, frames, cameras.fps


@dataclass
class StreamOutputs:
    """Per-result work of the options above; :meth:`finish` writes the exports."""

    args: argparse.Namespace
    rig: CameraRig
    skeleton: str
    fps: float | None
    smoother: OnlineSmoother | None = None
    overlay: Any = None
    recording: Any = None
    raw: list[dict[str, Any]] = field(default_factory=list)

    @staticmethod
    def check(args: argparse.Namespace, video_fps: float | None = None, opened: bool = False) -> None:
        """Checks the options: before anything is loaded, and again once ``--videos`` are
        ``opened`` (their frame rate ``video_fps``, None for image folders).

        Raises:
            ValueError: an option that needs a frame rate without one, ``--overlay`` without
                ``--videos``, or bad numbers.
        """
        fps = args.fps or video_fps
        if args.fps is not None and not args.fps > 0:
            raise ValueError(f"--fps: expected > 0, got {args.fps}")
        needs = [o for o, on in (("--smooth", args.smooth), ("--export", args.export), ("--overlay", args.overlay))
                 if on]
        if needs and fps is None and (opened or not args.videos):
            where = "image folders carry none" if args.videos else "only videos carry one"
            raise ValueError(f"{'/'.join(needs)}: needs the frame rate: give --fps ({where})")
        if args.overlay and not args.videos:
            raise ValueError("--overlay: draws over the input videos; needs --videos")
        if args.export_min_frames < 1 or args.max_gap < 0:
            raise ValueError(f"--export-min-frames / --max-gap: expected >= 1 / >= 0, got {args.export_min_frames} / "
                             f"{args.max_gap}")
        if args.rrd:
            from ..video.recording import rerun_module
            rerun_module("--rrd")
        if args.export and args.export_filter != "none":
            config = ButterworthConfig(args.cutoff, args.filter_order, args.max_gap)
            if fps is not None and not fps > 2 * config.cutoff_hz:
                raise ValueError(f"--cutoff: {config.cutoff_hz} Hz must be below half the frame rate ({fps:g} fps)")

    @classmethod
    def open(cls, args: argparse.Namespace, rig: CameraRig, skeleton: str, video_fps: float | None) -> "StreamOutputs":
        """Checks the options with the videos' frame rate (:meth:`check`) and opens the writers."""
        cls.check(args, video_fps, opened=True)
        fps = args.fps or video_fps
        out = cls(args, rig, skeleton, fps)
        if args.smooth:
            assert fps is not None
            out.smoother = OnlineSmoother(fps, OneEuroConfig(max_gap=args.max_gap))
        if args.overlay:
            from ..video.overlay import OverlayWriter
            assert fps is not None
            out.overlay = OverlayWriter(args.overlay, rig, fps, skeleton, scale=args.overlay_scale)
        if args.rrd or args.rerun:
            from ..video.recording import RerunRecording
            try:
                out.recording = RerunRecording(rig, skeleton, path=args.rrd, spawn=bool(args.rerun))
            except ValueError as exc:  # rerun-sdk missing: --rrd asked for a file (checked first), --rerun for a view
                if args.rrd:
                    raise
                log.warning("%s; --rerun skipped", exc)
        return out

    def butterworth(self) -> ButterworthConfig | None:
        """The exports' filter (None: ``--export-filter none``)."""
        if self.args.export_filter == "none":
            return None
        return ButterworthConfig(self.args.cutoff, self.args.filter_order, self.args.max_gap)

    def export_summary(self, tracks: list[Any]) -> str:
        """One line: the tracks exported and how they are filtered."""
        listed = ", ".join(f"P{t.id} {len(t.frames)}" for t in tracks[:8]) + (", ..." if len(tracks) > 8 else "")
        text = f"export: {len(tracks)} tracks ({listed} frames)"
        config = self.butterworth()
        if config is None:
            return text + ", unfiltered"
        shortest = 3 * (config.order // 2 + 1) + 1  # filtfilt's edge padding needs more samples than this
        short = [f"P{t.id}" for t in tracks if len(t.frames) < shortest]
        text += f", Butterworth {config.cutoff_hz:g} Hz order {config.order}"
        return text + (f" (shorter than {shortest} frames, left unfiltered: {' '.join(short)})" if short else "")

    def keep_done(self, doc: dict[str, Any]) -> None:
        """A frame that ``--resume`` kept from the earlier run: its people go into the exports."""
        if self.args.export:
            self.raw.append(doc)

    def on_result(self, result: Any, item: Any) -> None:
        """Keeps the raw tracks (exports), then smooths ``result.people`` in place (``--smooth``)
        and draws/logs the frame; call before the JSONL line is written."""
        if self.args.export:
            self.raw.append(result.to_json())
        if self.smoother is not None:
            result.people = self.smoother.smooth(result.frame, result.people)
        if self.overlay is not None and item.images is not None:
            self.overlay.add(result.frame, item.images, result.people)
        if self.recording is not None:
            self.recording.log(result.frame, result.people, item.images)

    def close(self) -> list[Path]:
        """Closes the overlay videos and the recording; returns their files."""
        written: list[Path] = []
        if self.overlay is not None:
            written += self.overlay.close()
            self.overlay = None
        if self.recording is not None:
            self.recording.close()
            self.recording = None
            if self.args.rrd:
                written.append(Path(self.args.rrd))
        return written

    def finish(self) -> list[Path]:
        """Closes the writers and writes the exports; returns every file written."""
        written = self.close()
        if self.args.export:
            assert self.fps is not None
            tracks = [t for t in collect_trajectories(self.raw) if len(t.frames) >= self.args.export_min_frames]
            stem = Path(self.args.export_stem) if self.args.export_stem else Path(self.args.out).with_suffix("")
            if not tracks:
                print(f"export: no track of {self.args.export_min_frames} frames or more to export (ids come from a "
                      "track's --track-min-hits-th frame); nothing written")
                return written
            print(self.export_summary(tracks))
            for fmt in self.args.export:
                files = export(fmt, tracks, stem, self.fps, self.butterworth())
                written += files
        return written
