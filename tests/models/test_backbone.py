"""The PoseResNet-50 backbone: official key layout, checkpoint loading, and, with random weights,
the real Panoptic HD frames: shapes, letterbox geometry, and evidence that lands in the volume
where the cameras say."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import data_path
from fastervoxelpose import Space, VolumeBuilder
from fastervoxelpose.models.backbone import IMAGENET_MEAN, IMAGENET_STD, PoseResNet, letterbox_image, official_key
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.rigs.formats import load_rig

VIEWS = ["00_03", "00_06", "00_12", "00_13", "00_23"]



@pytest.fixture(scope="module")
def net() -> PoseResNet:
    torch.manual_seed(0)
    return PoseResNet(num_joints=15).eval()


def frames(step: int = 0) -> tuple[list[np.ndarray], list[Path]]:
    import cv2

    root = data_path("panoptic", "hd_frames_160422")
    paths = [sorted((root / v).glob("*.jpg"))[step] for v in VIEWS]
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths], paths


def test_official_key_layout(net):
    keys = set(net.state_dict())
    for k in ("conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer1.0.downsample.0.weight",
              "layer1.0.downsample.1.running_var", "layer3.5.bn3.weight", "layer4.2.conv3.weight",
              "deconv_layers.0.weight", "deconv_layers.1.weight", "deconv_layers.3.weight", "deconv_layers.4.bias",
              "deconv_layers.6.weight", "deconv_layers.7.running_mean", "final_layer.weight", "final_layer.bias"):
        assert k in keys, k
    assert not any(k.startswith(("layer3.6", "layer4.3", "deconv_layers.9")) for k in keys)
    n = sum(p.numel() for p in net.parameters())
    assert 33.9e6 < n < 34.1e6, n  # PoseResNet-50: 34.0 M parameters
    assert tuple(net.state_dict()["deconv_layers.0.weight"].shape) == (2048, 256, 4, 4)
    assert official_key("module.backbone.layer2.1.bn2.weight") == "layer2.1.bn2.weight"
    assert official_key("module.root_net.v2v.0.weight") is None


def test_load_official_checkpoint(tmp_path, net):
    torch.manual_seed(1)
    other = PoseResNet(num_joints=15)
    ckpt = {"state_dict": {**{f"module.backbone.{k}": v for k, v in other.state_dict().items()},
                           "module.root_net.front_layers.0.weight": torch.zeros(3)}}
    torch.save(ckpt, tmp_path / "official.pth.tar")
    mine = PoseResNet(num_joints=15).load_official(tmp_path / "official.pth.tar")
    for k, v in other.state_dict().items():
        assert torch.equal(mine.state_dict()[k], v), k
    with pytest.raises(ValueError, match="final_layer.weight.*17 joints"):
        PoseResNet(num_joints=17).load_official(ckpt)
    with pytest.raises(ValueError, match="missing"):
        PoseResNet(num_joints=15).load_official({"conv1.weight": other.conv1.weight})


def test_real_panoptic_frames_random_weights(net):
    images, _ = frames()
    assert images[0].shape == (1080, 1920, 3)
    heatmaps, geometry = net.images_to_heatmaps(images[:2], input_size=(480, 256))
    assert heatmaps.shape == (2, 15, 64, 120) and heatmaps.dtype == np.float32 and np.isfinite(heatmaps).all()
    assert heatmaps.std() > 0
    # the full reference setting: 960x512 input -> 240x128 heatmaps, the Panoptic model's geometry
    x = letterbox_image(images[0], (960, 512))
    assert x.shape == (3, 512, 960)
    # 1920x1080 scaled by 0.5 to 960x540 does not fit 512 rows: scale 512/1080, bars left and right
    assert np.abs(x[:, :, :10]).max() == pytest.approx(np.abs(-IMAGENET_MEAN / IMAGENET_STD).max(), rel=1e-5)
    assert np.abs(x[:, :, 470:490]).std() > 0
    np.testing.assert_allclose(geometry.image_to_heatmap * 2, ModelConfig.panoptic().heatmap_geometry.image_to_heatmap)
    out = net(torch.from_numpy(x[None]))
    assert tuple(out.shape) == (1, 15, 128, 240)


def test_letterboxed_real_frames_land_in_the_volume_where_the_cameras_say():
    """A marker drawn at the projection of a 3D point on each real HD frame, taken through
    letterbox_image and stride-4 pooling (the backbone's geometry), back-projects to that point."""
    import cv2

    rig = load_rig(data_path("panoptic", "hd_frames_160422", "camera_parameters.json"), names=VIEWS)
    images, _ = frames(2)
    point = np.array([[300.0, -200.0, 1000.0]])
    input_size, heatmap_size = (960, 512), (240, 128)
    maps = []
    for cam, img in zip(rig, images):
        (u, v), ok = cam.project(point)[0][0], cam.project(point)[1][0]
        assert ok
        marked = img.copy()
        cv2.circle(marked, (int(round(u)), int(round(v))), 10, (255, 255, 255), -1)
        diff = np.abs(letterbox_image(marked, input_size) - letterbox_image(img, input_size)).sum(0)
        pooled = torch.nn.functional.avg_pool2d(torch.from_numpy(diff)[None, None], 4)[0, 0].numpy()
        maps.append(pooled / max(pooled.max(), 1e-6))
    from fastervoxelpose.core.geometry import HeatmapGeometry
    geometry = HeatmapGeometry.letterbox((1920, 1080), input_size, heatmap_size)
    heatmaps = np.stack(maps)[..., None].astype(np.float32)  # (V, H, W, 1)
    space = Space((4000.0, 4000.0, 2000.0), (0.0, 0.0, 1000.0), (41, 41, 21))
    volume = VolumeBuilder(rig, space, geometry).volume(heatmaps)[0]
    peak = space.index_to_world(np.array([np.unravel_index(np.argmax(volume), volume.shape)]))[0]
    assert np.linalg.norm(peak - point[0]) <= 110.0, peak  # within a voxel (100 mm)
