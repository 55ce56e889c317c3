"""``fastervoxelpose calib``: check a camera rig, or convert it between formats.

    fastervoxelpose calib check --rig Calib.toml [--space-center X Y Z --space-size X Y Z] [--picture PNG]
    fastervoxelpose calib convert --rig Calib.toml --to canonical --out rig.json

``check`` prints :func:`fastervoxelpose.rigs.check.check_rig`'s report (camera centres, viewing
directions, coverage of the capture space, warnings for the usual convention mistakes) and exits
with status 1 when there are errors (problems no 3D estimate survives), or warnings and ``--strict``; ``--picture`` also draws where
the rig sees. ``convert`` writes the rig in
another format (canonical JSON, VoxelPose JSON, Panoptic JSON, OpenCV YAML folder, Pose2Sim TOML).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.space import Space
from ..rigs import formats as rf
from ..rigs.check import check_rig
from .infer import add_rig_arguments, load_rig_arg

TARGETS = ("canonical", "voxelpose", "panoptic", "opencv", "pose2sim")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    check = sub.add_parser("check", help="summary and convention warnings for a rig and its capture space",
                           description="summary and convention warnings for a rig and its capture space")
    add_rig_arguments(check)
    check.add_argument("--space-center", nargs=3, type=float, metavar=("X", "Y", "Z"), help="capture-space centre, mm")
    check.add_argument("--space-size", nargs=3, type=float, metavar=("X", "Y", "Z"), default=None,
                       help="capture-space size, mm (default with --space-center: 8000 8000 2000)")
    check.add_argument("--strict", action="store_true", help="exit with status 1 when there are warnings")
    check.add_argument("--picture", metavar="PNG", default=None,
                       help="also draw where the rig sees (the share of each column seen by >= 2 cameras) to PNG")
    conv = sub.add_parser("convert", help="write a rig in another format",
                          description="write a rig in another format")
    add_rig_arguments(conv)
    conv.add_argument("--to", required=True, choices=TARGETS, help="output format")
    conv.add_argument("--out", required=True, help="output file (a folder for opencv: intri.yml + extri.yml)")


def run(args: argparse.Namespace) -> int:
    rig = load_rig_arg(args.rig, args.rig_format, args.rig_cameras,
                       tuple(args.image_size) if args.image_size else None)
    if args.action == "check":
        space = None
        if args.space_center is not None or args.space_size is not None:
            if args.space_center is None:
                raise ValueError("--space-center: needed with --space-size")
            space = Space(tuple(args.space_size or (8000.0, 8000.0, 2000.0)), tuple(args.space_center), (16, 16, 4))
        report = check_rig(rig, space)
        print(f"{args.rig}: {len(rig)} cameras, image sizes {sorted(set(map(str, rig.image_sizes)))}")
        print(report.text())
        if args.picture:
            from ..video.pictures import write_coverage_picture  # matplotlib only when a picture is asked for

            write_coverage_picture(rig, report.space, args.picture)
            print(f"wrote {args.picture}")
        return 1 if (report.errors or (args.strict and report.warnings)) else 0
    out = Path(args.out)
    if args.to == "canonical":
        rf.save_canonical(rig, out)
    elif args.to == "voxelpose":
        rf.save_voxelpose_json(rig, out)
    elif args.to == "panoptic":
        rf.save_panoptic(rig, out)
    elif args.to == "opencv":
        out.mkdir(parents=True, exist_ok=True)
        rf.save_opencv_yaml(rig, out / "intri.yml", out / "extri.yml")
    else:
        rf.save_pose2sim_toml(rig, out)
    print(f"wrote {len(rig)} cameras {rig.names} as {args.to} to {out}")
    return 0
