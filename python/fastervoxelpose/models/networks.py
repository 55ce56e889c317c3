"""The four networks of Faster VoxelPose (docs/METHOD.md §4.2, §4.4, §5).

* :class:`BirdsEyeNet` (HDN 2D, the reference's ``CenterNet``): bird's-eye map -> root heatmap,
  box size and (optionally, as in the paper) sub-voxel offset.
* :class:`HeightNet` (HDN 1D, ``C2CNet``): a height column -> a 1D root heatmap.
* :class:`PlaneNet` (JLN 2D, ``P2PNet``): one max-projected plane -> per-joint 2D maps; one network
  is shared by the xy, xz and yz planes.
* :class:`WeightNet`: one per-joint 2D map -> a confidence in (0, 1) used to fuse the planes.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import Basic, EncoderDecoder, Res, conv, head, init_weights

__all__ = ["BirdsEyeOutput", "BirdsEyeNet", "HeightNet", "PlaneNet", "WeightNet"]


class _Trunk(nn.Sequential):
    """Basic(in -> w/2, k7) -> Res(w/2 -> w) -> EncoderDecoder(w): the body of every 1D/2D network
    (the reference: w = 32, so 16 / 32 and 32 / 64 / 128 inside the encoder-decoder)."""

    def __init__(self, dim: int, in_channels: int, width: int = 32):
        if width < 2 or width % 2:
            raise ValueError(f"width: expected an even number of channels >= 2, got {width!r}")
        super().__init__(Basic(dim, in_channels, width // 2, 7), Res(dim, width // 2, width), EncoderDecoder(dim, width))


class BirdsEyeOutput(NamedTuple):
    """Raw outputs at every bird's-eye cell: ``heatmap`` (B, X, Y), ``size`` (B, 2, X, Y) (box
    width in x and y, divided by the cube size), ``offset`` (B, 2, X, Y) in voxels, or None."""

    heatmap: torch.Tensor
    size: torch.Tensor
    offset: torch.Tensor | None


class BirdsEyeNet(nn.Module):
    """HDN bird's-eye network: ``(B, C, X, Y)`` -> :class:`BirdsEyeOutput`; X and Y divisible by 4.

    Args:
        in_channels: input channels: one per joint, plus the coverage maps with
            ``ModelConfig.coverage_input`` (``ModelConfig.detector_channels``).
        offset_head: add the paper's sub-voxel offset branch (the released reference removed it).
        head_channels: hidden width of each branch (32).
        width: the trunk's width (32, the reference; see ``_Trunk``).
    """

    def __init__(self, in_channels: int, offset_head: bool = True, head_channels: int = 32, width: int = 32):
        super().__init__()
        self.trunk = _Trunk(2, in_channels, width)
        self.heatmap_head = head(2, width, 1, head_channels)
        self.size_head = head(2, width, 2, head_channels)
        self.offset_head = head(2, width, 2, head_channels) if offset_head else None
        init_weights(self)

    def forward(self, bev: torch.Tensor) -> BirdsEyeOutput:
        features = self.trunk(bev)
        offset = self.offset_head(features) if self.offset_head is not None else None
        return BirdsEyeOutput(self.heatmap_head(features)[:, 0], self.size_head(features), offset)


class HeightNet(nn.Module):
    """HDN height network: columns ``(P, J, Z)`` -> raw 1D heatmaps ``(P, Z)``; Z divisible by 4."""

    def __init__(self, num_joints: int):
        super().__init__()
        self.trunk = _Trunk(1, num_joints)
        self.output = conv(1, 32, 1, 1)
        init_weights(self)

    def forward(self, columns: torch.Tensor) -> torch.Tensor:
        return self.output(self.trunk(columns))[:, 0]


class PlaneNet(nn.Module):
    """JLN plane network: planes ``(P, J, N, N)`` -> raw per-joint maps ``(P, J, N, N)``; ``width``:
    the trunk's width (32, the reference)."""

    def __init__(self, num_joints: int, width: int = 32):
        super().__init__()
        self.trunk = _Trunk(2, num_joints, width)
        self.output = conv(2, width, num_joints, 1)
        init_weights(self)

    def forward(self, planes: torch.Tensor) -> torch.Tensor:
        return self.output(self.trunk(planes))


class WeightNet(nn.Module):
    """Confidence network: maps ``(P, J, N, N)`` -> weights ``(P, J)`` in (0, 1), each joint's map
    scored alone as a 1-channel image.

    conv3(1 -> 32) -> BN -> max-pool 2 -> ReLU -> global average -> Linear(32 -> 64) -> ReLU ->
    Linear(64 -> 1) -> sigmoid. PyTorch's default initialisation, as the reference (its init
    function is never called, §5).
    """

    def __init__(self, channels: int = 32, hidden: int = 64):
        super().__init__()
        self.features = nn.Sequential(conv(2, 1, channels, 3), nn.BatchNorm2d(channels), nn.MaxPool2d(2),
                                      nn.ReLU(inplace=True), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.score = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1),
                                   nn.Sigmoid())

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        p, j, h, w = maps.shape
        # Contiguous first: a channels-last input (the plane network's output) gave the 1-channel
        # maps strides that oneDNN ran 2x slower.
        x = maps.contiguous().reshape(p * j, 1, h, w)
        # onnxruntime runs the layers (it folds the batch norm itself) 1.4-1.8x faster than the
        # phase convolution below; torch runs the phase convolution 5-15x faster than the layers.
        if self.training or h % 2 or w % 2 or torch.onnx.is_in_onnx_export():
            features = self.features(x)
        else:
            features = self._pooled_features_eval(x)
        return self.score(features).reshape(p, j)

    #: Bytes of the eval path's intermediate per convolution call (the four pooling phases of every
    #: channel of a chunk of maps): 32 maps at 32^3, 8 at 64^3. Unchunked, it grows with people x
    #: joints and made the stage memory-bound (whole-batch intermediates of 24-94 MB ran 13-62 ms for
    #: 4 people at 64^3 on the AMX Xeon); a fixed 32 maps (16 MiB at 64^3) still ran 134-142 ms of
    #: CPU time for 4 people at 64^3 on one AVX2 core (AMD EPYC, 512 KB L2), 8 maps 40-50 ms.
    EVAL_CHUNK_BYTES = 4 << 20

    def _pooled_features_eval(self, x: torch.Tensor) -> torch.Tensor:
        """The same features in eval mode without the full-resolution intermediate: BN folded into
        the conv (exact: BN is per-channel affine with fixed statistics), and the 2x2 max-pool of
        the 3x3 convolution taken as one stride-2 4x4 convolution whose output channels are the
        four pooling phases (phase (a, b)'s kernel sits at offset (a, b) of the 4x4 window, zeros
        elsewhere), in chunks of maps."""
        conv, bn = cast(nn.Conv2d, self.features[0]), cast(nn.BatchNorm2d, self.features[1])
        assert bn.running_var is not None and bn.running_mean is not None and conv.bias is not None  # for mypy
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        weight = conv.weight * scale[:, None, None, None]
        bias = (conv.bias - bn.running_mean) * scale + bn.bias
        channels = weight.shape[0]
        phases = weight.new_zeros(4, channels, 1, 4, 4)
        for phase, (a, b) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
            phases[phase, :, :, a:a + 3, b:b + 3] = weight
        phases, phase_bias = phases.reshape(4 * channels, 1, 4, 4), bias.repeat(4)
        padded = F.pad(x, (1, 1, 1, 1))
        maps_per_chunk = max(1, self.EVAL_CHUNK_BYTES // (4 * channels * (x.shape[-2] // 2) * (x.shape[-1] // 2) * 4))
        # A TorchScript trace would freeze the chunk sizes of its example: no chunks there.
        chunks = [padded] if torch.jit.is_tracing() else padded.split(maps_per_chunk)
        features = []
        for chunk in chunks:
            pooled = F.conv2d(chunk, phases, phase_bias, stride=2).unflatten(1, (4, channels)).amax(dim=1)
            features.append(pooled.clamp_min(0).mean(dim=(-2, -1)))
        return torch.cat(features)
