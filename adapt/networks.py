"""Per-pixel embedding networks on RGB + XYZ (REFERENCE.md section 1), kept in a registry by name.

Every network maps (rgb Bx3xHxW, xyz Bx3xHxW) to Bx64xHxW unit-norm embeddings
and carries `config_name` (checked when a checkpoint is loaded) and
`config_options` (the keyword arguments it was built with).

- "small" (default): a light two-stream encoder-decoder (about 0.4 M parameters)
  that trains and adapts on 2 CPU cores; GroupNorm, so it behaves the same for
  batch 1, 2 or 16.
- "ucn": the reference model, two ResNet-34 streams at output stride 8 (layer3
  and layer4 dilated 2 and 4), each ending in a 1x1 conv to 64 channels,
  bilinear upsampling to the input size, "add" fusion, L2 normalisation. Written
  here (torchvision is not installed); BatchNorm as in UCN; trained from scratch.
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

from mvss_geo.errors import ConfigError

EMBEDDING_DIM = 64


class EmbeddingNet(nn.Module):
    """Base class: subclasses implement `features(rgb, xyz) -> BxCxHxW` (before normalisation)."""

    config_name: str = ""
    config_options: dict

    def __init__(self) -> None:
        super().__init__()
        self.config_options = {}

    def features(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """rgb, xyz: Bx3xHxW -> Bx64xHxW, L2-normalised over channels."""
        self._check(rgb, xyz)
        return F.normalize(self.features(rgb, xyz), p=2, dim=1)

    def _check(self, rgb: torch.Tensor, xyz: torch.Tensor) -> None:
        if rgb.shape != xyz.shape or rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"{self.config_name}: rgb {tuple(rgb.shape)} and xyz {tuple(xyz.shape)} must both be Bx3xHxW")

    def forward_strided(self, rgb: torch.Tensor, xyz: torch.Tensor) -> tuple[torch.Tensor, int]:
        """(unit-norm embeddings at the network's last resolution before the final upsampling, its stride).

        Training losses computed there (with labels[:, ::stride, ::stride]) skip the
        full-resolution upsampling and its backward pass. Default: `forward`, stride 1.
        """
        return self.forward(rgb, xyz), 1

    @property
    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


# ------------------------------------------------------------------- small
def _conv_gn(cin: int, cout: int, stride: int = 1, dilation: int = 1, groups: int = 8) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.GroupNorm(min(groups, cout), cout),
        nn.ReLU(inplace=True),
    )


class _SmallStream(nn.Module):
    """Encoder of one modality: features at strides 2, 4, 8."""

    def __init__(self, widths: tuple[int, int, int]) -> None:
        super().__init__()
        c2, c4, c8 = widths
        self.s2 = nn.Sequential(_conv_gn(3, c2, stride=2), _conv_gn(c2, c2))
        self.s4 = nn.Sequential(_conv_gn(c2, c4, stride=2), _conv_gn(c4, c4))
        self.s8 = nn.Sequential(_conv_gn(c4, c8, stride=2), _conv_gn(c8, c8, dilation=2))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f2 = self.s2(x)
        f4 = self.s4(f2)
        return [f2, f4, self.s8(f4)]


class SmallEmbeddingNet(EmbeddingNet):
    """Two-stream (RGB, XYZ) U-Net-like encoder-decoder at strides 2-8, streams fused by addition at every
    scale; a dilated context block at stride 8; decoder back to stride 2, 1x1 conv to 64 and bilinear
    upsampling to the input size (as UCN upsamples its stride-8 output)."""

    config_name = "small"

    def __init__(self, widths: tuple[int, int, int, int] = (16, 32, 64, 96), dim: int = EMBEDDING_DIM) -> None:
        super().__init__()
        self.config_options = {"widths": list(widths), "dim": dim}
        c2, c4, c8, cc = widths
        self.rgb_stream = _SmallStream((c2, c4, c8))
        self.xyz_stream = _SmallStream((c2, c4, c8))
        self.context = nn.Sequential(_conv_gn(c8, cc, dilation=2), _conv_gn(cc, cc, dilation=4))
        self.up4 = _conv_gn(cc + c4, c8)
        self.up2 = _conv_gn(c8 + c2, 32)
        self.head = nn.Conv2d(32, dim, 1)

    @staticmethod
    def _up_cat(x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return torch.cat([x, skip], dim=1)

    def features_stride2(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        f2, f4, f8 = (a + b for a, b in zip(self.rgb_stream(rgb), self.xyz_stream(xyz)))
        x = self.context(f8)
        x = self.up4(self._up_cat(x, f4))
        x = self.up2(self._up_cat(x, f2))
        return self.head(x)

    def features(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        return F.interpolate(self.features_stride2(rgb, xyz), size=rgb.shape[-2:], mode="bilinear",
                             align_corners=False)

    def forward_strided(self, rgb: torch.Tensor, xyz: torch.Tensor) -> tuple[torch.Tensor, int]:
        self._check(rgb, xyz)
        if rgb.shape[-1] % 2 or rgb.shape[-2] % 2:
            return self.forward(rgb, xyz), 1
        return F.normalize(self.features_stride2(rgb, xyz), p=2, dim=1), 2


# --------------------------------------------------------------------- ucn
class _BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet34Stride8(nn.Module):
    """ResNet-34 trunk (torchvision layout: layers of 3, 4, 6, 3 basic blocks) with layer3/layer4
    dilated (2, 4) instead of strided, so the output stride is 8 and the output has 512 channels."""

    def __init__(self, in_channels: int = 3) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self._cin = 64
        self.layer1 = self._make_layer(64, 3)
        self.layer2 = self._make_layer(128, 4, stride=2)
        self.layer3 = self._make_layer(256, 6, dilation=2)
        self.layer4 = self._make_layer(512, 3, dilation=4)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _make_layer(self, cout: int, blocks: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
        downsample = None
        if stride != 1 or self._cin != cout:
            downsample = nn.Sequential(nn.Conv2d(self._cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
        # torchvision's dilated ResNets use dilation // 2 in the first block of a dilated layer
        layers = [_BasicBlock(self._cin, cout, stride, max(1, dilation // 2), downsample)]
        self._cin = cout
        layers += [_BasicBlock(cout, cout, 1, dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class UCNEmbeddingNet(EmbeddingNet):
    """UCN's two-stream ResNet-34 embedding network ("add" fusion, output stride 8)."""

    config_name = "ucn"

    def __init__(self, dim: int = EMBEDDING_DIM) -> None:
        super().__init__()
        self.config_options = {"dim": dim}
        self.rgb_trunk = ResNet34Stride8()
        self.xyz_trunk = ResNet34Stride8()
        self.rgb_head = nn.Conv2d(512, dim, 1)
        self.xyz_head = nn.Conv2d(512, dim, 1)

    def features(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        size = rgb.shape[-2:]
        a = F.interpolate(self.rgb_head(self.rgb_trunk(rgb)), size=size, mode="bilinear", align_corners=False)
        b = F.interpolate(self.xyz_head(self.xyz_trunk(xyz)), size=size, mode="bilinear", align_corners=False)
        return a + b


# ---------------------------------------------------------------- registry
NETWORKS: dict[str, Callable[..., EmbeddingNet]] = {
    "small": SmallEmbeddingNet,
    "ucn": UCNEmbeddingNet,
}
DEFAULT_NETWORK = "small"


def build_network(name: str = DEFAULT_NETWORK, **options) -> EmbeddingNet:
    """Build the embedding network registered as `name` (see NETWORKS) with its keyword options."""
    if name not in NETWORKS:
        raise ConfigError(f"unknown segmentation network {name!r}; known: {', '.join(sorted(NETWORKS))}")
    try:
        net = NETWORKS[name](**options)
    except TypeError as exc:
        raise ConfigError(f"network {name!r}: bad options {options}: {exc}") from exc
    net.config_name = name
    return net
