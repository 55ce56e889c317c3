"""The optional 2D backbone: PoseResNet-50 (Xiao et al., "Simple Baselines", ECCV 2018), as used by
VoxelPose / Faster VoxelPose (docs/METHOD.md §2), turning images into joint heatmaps.

* ResNet-50 (conv1 7x7/2, max-pool, bottleneck stages 3-4-6-3, stride 32), then three 4x4
  stride-2 deconvolutions of 256 channels (BN + ReLU) and a 1x1 ``final_layer`` to J joints:
  output stride 4 (960x512 input -> 240x128 heatmaps).
* Parameter names follow the official PoseResNet layout (``conv1``, ``bn1``,
  ``layer1.0.conv1`` ... ``layer4.2.bn3``, ``layer*.0.downsample.{0,1}``, ``deconv_layers.{0,1,3,4,6,7}``,
  ``final_layer``), so :meth:`PoseResNet.load_official` loads an official backbone checkpoint
  (e.g. the Panoptic ``pose_resnet50`` file the reference ships) after stripping the ``module.``
  / ``backbone.`` prefixes those files carry.
* :func:`letterbox_image` is the reference's preprocessing: the image is scaled uniformly to fit
  the input with its centre on the input's centre (the same affine as
  :meth:`fastervoxelpose.HeatmapGeometry.letterbox`), then normalised with the ImageNet mean/std.
  :meth:`PoseResNet.images_to_heatmaps` returns heatmaps and that geometry, ready for the model.

No weights ship with the package; without a checkpoint the network has random weights (tests use
it for shapes and geometry).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from ..core.geometry import HeatmapGeometry

__all__ = ["PoseResNet", "letterbox_image", "IMAGENET_MEAN", "IMAGENET_STD", "official_key"]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes * 4:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes * 4, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(planes * 4))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + (x if self.downsample is None else self.downsample(x)))


class PoseResNet(nn.Module):
    """PoseResNet-``depth`` (50 by default) with ``num_joints`` output heatmaps at stride 4.

    ``forward(images)``: ``(B, 3, H, W)`` normalised images -> ``(B, J, H/4, W/4)`` heatmaps.
    """

    LAYERS = {50: (3, 4, 6, 3), 101: (3, 4, 23, 3), 152: (3, 8, 36, 3)}

    def __init__(self, num_joints: int = 15, depth: int = 50, deconv_channels: int = 256):
        super().__init__()
        if depth not in self.LAYERS:
            raise ValueError(f"depth: expected one of {sorted(self.LAYERS)}, got {depth!r}")
        if not isinstance(num_joints, int) or num_joints < 1:
            raise ValueError(f"num_joints: expected a positive integer, got {num_joints!r}")
        self.num_joints = num_joints
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        inplanes = 64
        for i, (planes, blocks) in enumerate(zip((64, 128, 256, 512), self.LAYERS[depth])):
            layers = []
            for b in range(blocks):
                layers.append(Bottleneck(inplanes, planes, stride=(1 if i == 0 or b else 2)))
                inplanes = planes * 4
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
        deconv: list[nn.Module] = []
        for _ in range(3):
            deconv += [nn.ConvTranspose2d(inplanes, deconv_channels, 4, stride=2, padding=1, output_padding=0,
                                          bias=False), nn.BatchNorm2d(deconv_channels), nn.ReLU(inplace=True)]
            inplanes = deconv_channels
        self.deconv_layers = nn.Sequential(*deconv)
        self.final_layer = nn.Conv2d(deconv_channels, num_joints, 1)
        for m in self.deconv_layers.modules():
            if isinstance(m, nn.ConvTranspose2d):
                nn.init.normal_(m.weight, std=0.001)
        nn.init.normal_(self.final_layer.weight, std=0.001)
        if self.final_layer.bias is not None:
            nn.init.zeros_(self.final_layer.bias)
        self.layer1: nn.Sequential
        self.layer2: nn.Sequential
        self.layer3: nn.Sequential
        self.layer4: nn.Sequential

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (B, 3, H, W), got {tuple(images.shape)}")
        if images.shape[2] % 32 or images.shape[3] % 32:
            raise ValueError(f"images: expected H and W divisible by 32, got {tuple(images.shape[2:])}")
        x = self.maxpool(self.relu(self.bn1(self.conv1(images))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.final_layer(self.deconv_layers(x))

    # --- official checkpoints --------------------------------------------------------------------
    def load_official(self, source: str | Path | Mapping[str, torch.Tensor], strict: bool = True) -> "PoseResNet":
        """Loads an official PoseResNet state dict (a ``.pth``/``.pth.tar`` path, a checkpoint dict
        with ``state_dict``, or the mapping itself); ``module.`` / ``backbone.`` prefixes are
        stripped and keys of other sub-networks (e.g. a whole VoxelPose model's ``root_net``) are
        ignored. A ``final_layer`` of another joint count is an error naming both shapes."""
        if isinstance(source, (str, Path)):
            state: Any = torch.load(str(source), map_location="cpu", weights_only=True)
        else:
            state = source
        if isinstance(state, Mapping) and "state_dict" in state:
            state = state["state_dict"]
        if not isinstance(state, Mapping):
            raise ValueError(f"source: expected a state dict, got {type(state).__name__}")
        own = self.state_dict()
        mapped: dict[str, torch.Tensor] = {}
        for key, value in state.items():
            k = official_key(str(key))
            if k is None or k not in own:
                continue
            if tuple(value.shape) != tuple(own[k].shape):
                raise ValueError(f"source: {key}: expected shape {tuple(own[k].shape)}, got {tuple(value.shape)}"
                                 + (f" (the model has {self.num_joints} joints)" if k.startswith("final_layer") else ""))
            mapped[k] = value
        missing = sorted(set(own) - set(mapped))
        if strict and missing:
            raise ValueError(f"source: {len(missing)} backbone keys missing, e.g. {missing[:3]}")
        self.load_state_dict(mapped, strict=False)
        return self

    # --- images -> heatmaps -------------------------------------------------------------------
    @torch.no_grad()
    def images_to_heatmaps(self, images: Sequence[np.ndarray], input_size: tuple[int, int] = (960, 512),
                           batch: int = 8) -> tuple[np.ndarray, HeatmapGeometry]:
        """RGB uint8 images ``(H, W, 3)`` of one size (one per view) -> heatmaps ``(V, J, h, w)``
        float32 and the :class:`HeatmapGeometry` that maps image pixels onto them."""
        if not images:
            raise ValueError("images: expected at least one image")
        sizes = {(im.shape[1], im.shape[0]) for im in images}
        if len(sizes) != 1:
            raise ValueError(f"images: expected one size for every view, got {sorted(sizes)}")
        image_size = sizes.pop()
        geometry = HeatmapGeometry.letterbox(image_size, input_size)
        device = next(self.parameters()).device
        out = []
        was = self.training
        self.eval()
        try:
            for i in range(0, len(images), batch):
                x = np.stack([letterbox_image(im, input_size) for im in images[i:i + batch]])
                out.append(self(torch.from_numpy(x).to(device)).float().cpu().numpy())
        finally:
            self.train(was)
        return np.concatenate(out), geometry


def official_key(key: str) -> str | None:
    """An official checkpoint key -> ours: strips ``module.`` and ``backbone.``; None for keys of
    other sub-networks."""
    for prefix in ("module.", "backbone."):
        if key.startswith(prefix):
            key = key[len(prefix):]
    head = key.split(".", 1)[0]
    if head in ("conv1", "bn1", "layer1", "layer2", "layer3", "layer4", "deconv_layers", "final_layer"):
        return key
    return None


def letterbox_affine(image_size: tuple[int, int], input_size: tuple[int, int]) -> np.ndarray:
    """The 2x3 image -> input affine of the letterbox (uniform scale, centred)."""
    (W, H), (Wi, Hi) = image_size, input_size
    s = min(Wi / W, Hi / H)
    return np.array([[s, 0.0, (Wi - s * W) / 2], [0.0, s, (Hi - s * H) / 2]])


def letterbox_image(image: np.ndarray, input_size: tuple[int, int] = (960, 512)) -> np.ndarray:
    """RGB uint8 ``(H, W, 3)`` -> the network input ``(3, Hi, Wi)`` float32: letterboxed (zero
    bars; the affine of :meth:`HeatmapGeometry.letterbox`) and ImageNet-normalised."""
    import cv2

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3) RGB, got {image.shape}")
    H, W = image.shape[:2]
    A = letterbox_affine((W, H), input_size)
    warped = cv2.warpAffine(image, A, tuple(int(v) for v in input_size), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    x = (warped.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))
