"""Building blocks shared by the 2D and 1D networks (docs/METHOD.md §4.1).

Every block takes ``dim`` (1 or 2) so the bird's-eye network, the plane network and the height
network are built from the same code: the 1D blocks are the 2D ones with ``Conv1d``/``BatchNorm1d``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["Basic", "Res", "Pool", "Up", "EncoderDecoder", "conv", "batch_norm", "init_weights", "head"]

_CONV = {1: nn.Conv1d, 2: nn.Conv2d}
_DECONV = {1: nn.ConvTranspose1d, 2: nn.ConvTranspose2d}
_BN = {1: nn.BatchNorm1d, 2: nn.BatchNorm2d}
_POOL = {1: nn.MaxPool1d, 2: nn.MaxPool2d}


def _check_dim(dim: int) -> int:
    if dim not in (1, 2):
        raise ValueError(f"dim: expected 1 or 2, got {dim!r}")
    return dim


def conv(dim: int, in_channels: int, out_channels: int, kernel_size: int) -> nn.Module:
    """Stride-1 'same' convolution with bias (kernel sizes are odd)."""
    return _CONV[_check_dim(dim)](in_channels, out_channels, kernel_size, stride=1, padding=(kernel_size - 1) // 2)


def batch_norm(dim: int, channels: int) -> nn.Module:
    return _BN[_check_dim(dim)](channels)


class Basic(nn.Sequential):
    """conv k x k (bias) -> BN -> ReLU."""

    def __init__(self, dim: int, in_channels: int, out_channels: int, kernel_size: int):
        super().__init__(conv(dim, in_channels, out_channels, kernel_size), batch_norm(dim, out_channels),
                         nn.ReLU(inplace=True))


class Res(nn.Module):
    """[conv3 -> BN -> ReLU -> conv3 -> BN] + skip, then ReLU; the skip is conv1 -> BN when the
    width changes, the identity otherwise."""

    def __init__(self, dim: int, in_channels: int, out_channels: int):
        super().__init__()
        self.body = nn.Sequential(
            conv(dim, in_channels, out_channels, 3), batch_norm(dim, out_channels), nn.ReLU(inplace=True),
            conv(dim, out_channels, out_channels, 3), batch_norm(dim, out_channels))
        self.skip: nn.Module = nn.Identity()
        if in_channels != out_channels:
            self.skip = nn.Sequential(conv(dim, in_channels, out_channels, 1), batch_norm(dim, out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.body(x) + self.skip(x))


class Pool(nn.Module):
    """Max-pool, kernel 2, stride 2."""

    def __init__(self, dim: int):
        super().__init__()
        self.pool = _POOL[_check_dim(dim)](kernel_size=2, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(x)


class Up(nn.Sequential):
    """Transposed conv (kernel 2, stride 2) -> BN -> ReLU: doubles the spatial size."""

    def __init__(self, dim: int, in_channels: int, out_channels: int):
        super().__init__(_DECONV[_check_dim(dim)](in_channels, out_channels, kernel_size=2, stride=2, padding=0),
                         batch_norm(dim, out_channels), nn.ReLU(inplace=True))


class EncoderDecoder(nn.Module):
    """32 -> 32 channels through two pooling stages (32/64/128 wide) and back, with additive skips.
    Spatial sizes must be divisible by 4."""

    def __init__(self, dim: int, width: int = 32):
        super().__init__()
        w1, w2, w3 = width, 2 * width, 4 * width
        self.skip1 = Res(dim, w1, w1)
        self.down1 = nn.Sequential(Pool(dim), Res(dim, w1, w2))
        self.skip2 = Res(dim, w2, w2)
        self.down2 = nn.Sequential(Pool(dim), Res(dim, w2, w3))
        self.middle = nn.Sequential(Res(dim, w3, w3), Res(dim, w3, w3))
        self.up2 = Up(dim, w3, w2)
        self.decode1 = Res(dim, w2, w2)
        self.up1 = Up(dim, w2, w1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skip1 = self.skip1(x)
        x = self.down1(x)
        skip2 = self.skip2(x)
        x = self.middle(self.down2(x))
        x = self.up2(x) + skip2
        x = self.up1(self.decode1(x)) + skip1
        return x


def head(dim: int, in_channels: int, out_channels: int, hidden: int = 32) -> nn.Sequential:
    """Output branch: conv3 -> ReLU -> conv1, raw output (no activation)."""
    return nn.Sequential(conv(dim, in_channels, hidden, 3), nn.ReLU(inplace=True), conv(dim, hidden, out_channels, 1))


def init_weights(module: nn.Module, std: float = 0.001) -> None:
    """The reference initialisation: every (transposed) conv weight ~ N(0, std^2), bias 0; BN keeps
    PyTorch's defaults."""
    for m in module.modules():
        if isinstance(m, (nn.Conv1d, nn.Conv2d, nn.ConvTranspose1d, nn.ConvTranspose2d)):
            nn.init.normal_(m.weight, mean=0.0, std=std)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
