"""Embedding Faster VoxelPose in your own PyTorch code.

The model is an ordinary ``nn.Module``: heatmaps ``(B, V, J, H, W)`` from any 2D network and a
:class:`fastervoxelpose.CameraRig` in, a structured :class:`PoseOutput` out. This example

1. builds a 4-camera rig from OpenCV-style intrinsics and look-at extrinsics,
2. wraps the model in a user module that also owns a (toy) 2D heatmap refiner,
3. trains both with the user's own optimisers on synthetic frames (the reference's scheme: one
   Adam for the detection network, one for the joint network),
4. saves a checkpoint, reloads it and runs bf16 channels-last inference.

Run it: ``python examples/embed_in_pytorch.py`` (about a minute on 2 CPU cores; the test suite
runs a few steps of it). Everything is in world millimetres, z up.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fastervoxelpose import Camera, CameraRig, HeatmapGeometry, Space
from fastervoxelpose.io.checkpoints import load_checkpoint, save_checkpoint
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose, LossConfig, PoseTargets

logger = logging.getLogger("embed_in_pytorch")

IMAGE_SIZE = (640, 480)
JOINTS = 4


def look_at_camera(centre: np.ndarray, target: np.ndarray, name: str) -> Camera:
    """A pinhole camera at ``centre`` looking at ``target``, world z up."""
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])  # rows: camera x (right), y (down), z (forward)
    K = np.array([[500.0, 0, IMAGE_SIZE[0] / 2], [0, 500.0, IMAGE_SIZE[1] / 2], [0, 0, 1]])
    return Camera.from_rotation_centre(R, centre, K, image_size=IMAGE_SIZE, name=name)


def make_rig() -> CameraRig:
    angles = np.deg2rad([20, 110, 200, 290])
    return CameraRig(tuple(look_at_camera(np.array([4500 * np.cos(a), 4500 * np.sin(a), 2500.0]),
                                          np.array([0.0, 0.0, 900.0]), f"cam{i}") for i, a in enumerate(angles)))


def make_config() -> ModelConfig:
    return ModelConfig(space=Space((4000.0, 4000.0, 2000.0), (0.0, 0.0, 800.0), (32, 32, 8)),
                       heatmap_geometry=HeatmapGeometry.resize(IMAGE_SIZE, (80, 60)),
                       num_joints=JOINTS, skeleton="toy4", root_joints=(0,), cube_voxels=16, max_people=4,
                       min_score=0.05)


#: The joint network trains on the ground-truth roots and boxes (stable from step 0); the
#: loss settings are the training side's, apart from the model's config.
LOSSES = LossConfig(train_proposals="ground_truth")


def synthetic_frame(rig: CameraRig, geometry: HeatmapGeometry, people: int, rng: np.random.Generator):
    """Random people and the Gaussian heatmaps ``(V, J, h, w)`` a perfect 2D detector would give."""
    roots = np.stack([rng.uniform(-1200, 1200, people), rng.uniform(-1200, 1200, people),
                      rng.uniform(850, 1000, people)], axis=-1)
    poses = roots[:, None] + rng.uniform(-400, 400, (people, JOINTS, 3)) * (np.arange(JOINTS) > 0)[:, None]
    w, h = geometry.heatmap_size
    ys, xs = np.mgrid[0:h, 0:w]
    maps = np.zeros((len(rig), JOINTS, h, w), np.float32)
    for v, cam in enumerate(rig):
        pixels, ok = cam.project(poses.reshape(-1, 3))
        coords = geometry.image_to_heatmap_points(np.nan_to_num(pixels))
        for (x, y), visible, j in zip(coords, ok, np.tile(np.arange(JOINTS), people)):
            if visible:
                maps[v, j] = np.maximum(maps[v, j], np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * 1.5 ** 2)))
    return maps, poses.astype(np.float32)


class HeatmapRefiner(nn.Module):
    """Stands in for *your* 2D network: any module producing per-view joint heatmaps works."""

    def __init__(self, joints: int):
        super().__init__()
        self.conv = nn.Conv2d(joints, joints, 3, padding=1)
        nn.init.dirac_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)

    def forward(self, heatmaps: torch.Tensor) -> torch.Tensor:  # (B, V, J, H, W)
        b, v = heatmaps.shape[:2]
        return self.conv(heatmaps.flatten(0, 1)).clamp(0, 1).unflatten(0, (b, v))


class MultiViewPosePipeline(nn.Module):
    """A user pipeline: 2D refiner -> Faster VoxelPose -> a list of people per frame."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.refiner = HeatmapRefiner(config.num_joints)
        self.pose3d = FasterVoxelPose(config)

    def forward(self, heatmaps: torch.Tensor, rig: CameraRig, targets: PoseTargets | None = None):
        # The volume back-projection is not differentiable w.r.t. the heatmaps, so the 2D
        # network must be trained by its own 2D loss; here it runs frozen-style (no_grad).
        with torch.no_grad():
            heatmaps = self.refiner(heatmaps)
        return self.pose3d(heatmaps, rig, targets, loss_config=LOSSES if targets is not None else None)

    @staticmethod
    def people(output) -> list[list[dict]]:
        """The valid slots of each frame as ``{"pose": (J, 3) mm, "score": float}``."""
        return [[{"pose": output.poses[b, k].cpu().numpy(), "score": float(output.scores[b, k])}
                 for k in torch.nonzero(output.valid[b]).flatten().tolist()]
                for b in range(output.poses.shape[0])]


def main(steps: int = 150, batch_size: int = 2, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    rig, config = make_rig(), make_config()
    pipeline = MultiViewPosePipeline(config)

    # Two optimisers as in the reference (no gradient flows from the joint network into the
    # detector: its proposals are detached and the volumes are data).
    model = pipeline.pose3d
    detector = [*model.birds_eye.parameters(), *model.height.parameters()]
    joints = [*model.plane_net.parameters(), *model.weight_net.parameters()]
    optimisers = [torch.optim.Adam(detector, lr=1e-3), torch.optim.Adam(joints, lr=5e-4)]

    frames = [synthetic_frame(rig, config.heatmap_geometry, int(rng.integers(1, 4)), rng) for _ in range(8)]
    pipeline.train()
    history = []
    for step in range(steps):
        chosen = [frames[i] for i in rng.choice(len(frames), batch_size, replace=False)]
        most = max(len(p) for _, p in chosen)
        poses = np.zeros((batch_size, most, JOINTS, 3), np.float32)
        for b, (_, p) in enumerate(chosen):
            poses[b, :len(p)] = p
        heatmaps = torch.from_numpy(np.stack([m for m, _ in chosen]))
        targets = PoseTargets(torch.from_numpy(poses), torch.tensor([len(p) for _, p in chosen]))
        out = pipeline(heatmaps, rig, targets)
        for opt in optimisers:
            opt.zero_grad()
        out.loss.backward()
        for opt in optimisers:
            opt.step()
        history.append(float(out.loss.detach()))
        if step % 25 == 0:
            logger.info("step %d loss %.1f %s", step, history[-1],
                        {k: round(float(v.detach()), 4) for k, v in out.losses.items()})

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pose3d.safetensors"
        save_checkpoint(model, path, extra={"steps": steps})
        pipeline.pose3d = load_checkpoint(path).optimize_for_inference(bf16=True)
    pipeline.eval()
    heatmaps, truth = frames[0]
    with torch.no_grad():
        out = pipeline(torch.from_numpy(heatmaps)[None], rig)
    people = MultiViewPosePipeline.people(out)
    for person in people[0]:
        error = np.linalg.norm(truth[:, None] - person["pose"][None], axis=-1).mean(-1).min()
        logger.info("person score %.3f, mean joint error to the nearest true person %.0f mm",
                    person["score"], error)
    return {"losses": history, "output": out, "people": people, "truth": truth}


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main()
