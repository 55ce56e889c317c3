"""Writes the made-up RTMO-format detector of docs/EXPORTS.md for the real Panoptic HD frames.

No detector model can be downloaded on the machine that builds this project, so the docs' run from
images to TRC/C3D/BVH goes through a made-up ONNX model in the format of rtmlib's RTMO
(:mod:`fastervoxelpose.video.made_up`). For each of the 25 images of
``../shared/data/panoptic/hd_frames_160422`` (5 time steps x cameras 00_03 00_06 00_12 00_13 00_23)
it memorises the COCO-17 keypoints of the three real people of Panoptic 160906_band1 frame 168
(their 3D ground truth, projected through these cameras). Those people were not in the 160422
pictures: the overlay draws them where they would stand. With a real model (rtmlib downloads it
when ``--detector-model`` is left out), the same ``infer`` command detects the people in the images.

    python examples/made_up_detector.py made_up_rtmo.onnx
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from fastervoxelpose.datasets.panoptic import panoptic_to_world_mm
from fastervoxelpose.rigs.formats import load_panoptic
from fastervoxelpose.core.skeletons import convert
from fastervoxelpose.video.made_up import write_memory_detector

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "panoptic"
CAMERAS = ["00_03", "00_06", "00_12", "00_13", "00_23"]


def people_3d() -> tuple[np.ndarray, np.ndarray]:
    """The COCO-17 joints (P, 17, 3) world mm and confidences (P, 17) of 160906_band1 frame 168."""
    doc = json.loads((DATA / "160906_band1" / "hdPose3d_stage1_coco19" / "body3DScene_00000168.json").read_text())
    bodies = np.array([np.asarray(b["joints19"], dtype=np.float64).reshape(19, 4) for b in doc["bodies"]])
    world = panoptic_to_world_mm(bodies[..., :3])
    return convert(world, "panoptic19", "coco17", np.clip(bodies[..., 3], 0.0, 1.0))


def main(out: str) -> None:
    root = DATA / "hd_frames_160422"
    rig = load_panoptic(root / "camera_parameters.json", CAMERAS)
    joints, conf = people_3d()
    images, people = [], []
    for cam in rig:
        flat = joints.reshape(-1, 3)
        known = np.all(np.isfinite(flat), axis=1)
        uv, ok = np.full((len(flat), 2), np.nan), np.zeros(len(flat), dtype=bool)
        uv[known], ok[known] = cam.project(flat[known])
        uv, ok = uv.reshape(len(joints), 17, 2), ok.reshape(len(joints), 17)
        keypoints = np.concatenate([uv, np.where(ok, conf, 0.0)[..., None]], axis=-1)
        for path in sorted((root / cam.name).glob("*.jpg")):
            images.append(cv2.imread(str(path), cv2.IMREAD_COLOR))
            people.append(keypoints[ok.sum(axis=1) >= 5])  # people mostly inside this view
    print(f"wrote {write_memory_detector(out, images, people)}: {len(images)} images, "
          f"{sum(len(p) for p in people)} people")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "made_up_rtmo.onnx")
