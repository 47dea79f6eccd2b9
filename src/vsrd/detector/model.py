"""The network: a backbone (EfficientNet-Lite0, :mod:`~vsrd.detector.efficientnet`, or a small
ResNet), a top-down upsampling neck to stride 4, and one head per output.

Plain PyTorch (no compiled ops, no torchvision). The ResNet, neck and heads use GroupNorm, so
small batches, DDP and eval mode all behave the same; the pretrained EfficientNet keeps its
BatchNorm on the ImageNet statistics (:meth:`MonocularDetector.train`). Output channels:
:func:`head_channels`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

from vsrd.detector.config import ModelConfig
from vsrd.detector.efficientnet import (
    FEATURE_CHANNELS,
    EfficientNetLite0Features,
    freeze_batch_norm,
    load_pretrained_features,
)
from vsrd.detector.targets import head_channels


def _norm(channels: int, groups: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(groups, channels), channels)


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with a (projected) identity shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int, groups: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = _norm(out_channels, groups)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = _norm(out_channels, groups)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                _norm(out_channels, groups),
            )

    def forward(self, features: Tensor) -> Tensor:
        out = F.relu(self.norm1(self.conv1(features)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + self.shortcut(features))


class Backbone(nn.Module):
    """Stem (stride 2) and four residual stages at strides 4, 8, 16, 32."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        groups = config.group_norm_groups
        self.stem = nn.Sequential(
            nn.Conv2d(3, config.stem_channels, 3, 2, 1, bias=False),
            _norm(config.stem_channels, groups),
            nn.ReLU(inplace=True),
        )
        stages = []
        in_channels = config.stem_channels
        for out_channels in config.stage_channels:
            blocks = [BasicBlock(in_channels, out_channels, 2, groups)]
            blocks += [
                BasicBlock(out_channels, out_channels, 1, groups)
                for _ in range(config.blocks_per_stage - 1)
            ]
            stages.append(nn.Sequential(*blocks))
            in_channels = out_channels
        self.stages = nn.ModuleList(stages)

    def forward(self, image: Tensor) -> list[Tensor]:
        features = self.stem(image)
        levels = []
        for stage in self.stages:
            features = stage(features)
            levels.append(features)
        return levels


def backbone_channels(config: ModelConfig) -> tuple[int, ...]:
    """Channels of the backbone's levels at strides 4, 8, 16, 32."""
    if config.backbone == "efficientnet_lite0":
        return FEATURE_CHANNELS
    return tuple(config.stage_channels)


def build_backbone(config: ModelConfig) -> nn.Module:
    """The backbone named by ``config.backbone`` with fresh (random) weights."""
    if config.backbone == "efficientnet_lite0":
        return EfficientNetLite0Features()
    if config.backbone == "resnet":
        return Backbone(config)
    raise ValueError(f"unknown backbone {config.backbone!r}")


class UpsamplingNeck(nn.Module):
    """Top-down path: each coarser level is upsampled and added to the next finer one."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        channels = config.neck_channels
        self.lateral = nn.ModuleList(
            nn.Conv2d(stage, channels, 1) for stage in backbone_channels(config)
        )
        self.smooth = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, 1, bias=False),
            _norm(channels, config.group_norm_groups),
            nn.ReLU(inplace=True),
        )

    def forward(self, levels: list[Tensor]) -> Tensor:
        features = self.lateral[-1](levels[-1])
        for lateral, level in zip(reversed(self.lateral[:-1]), reversed(levels[:-1])):
            features = F.interpolate(features, size=level.shape[-2:], mode="nearest")
            features = features + lateral(level)
        return self.smooth(features)


class MonocularDetector(nn.Module):
    """CenterNet-style monocular 3D detector; ``forward`` returns raw head maps at stride 4."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = build_backbone(config)
        self.frozen_batch_norm = False
        """True once ImageNet weights are loaded with ``batch_norm="frozen"``: BatchNorm then
        stays on their statistics."""
        self.neck = UpsamplingNeck(config)
        self.heads = nn.ModuleDict(
            {
                name: nn.Sequential(
                    nn.Conv2d(config.neck_channels, config.head_channels, 3, 1, 1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(config.head_channels, channels, 1),
                )
                for name, channels in head_channels(config).items()
            }
        )
        self._initialise_heads()

    def _initialise_heads(self) -> None:
        for name, head in self.heads.items():
            last = head[-1]
            nn.init.normal_(last.weight, std=0.001)
            nn.init.zeros_(last.bias)
        prior = self.config.heatmap_prior
        nn.init.constant_(self.heads["heatmap"][-1].bias, math.log(prior / (1 - prior)))
        nn.init.constant_(self.heads["depth"][-1].bias, math.log(self.config.initial_depth))
        orientation_bias = self.heads["orientation"][-1].bias
        bins = self.config.orientation_bins
        with torch.no_grad():
            orientation_bias[bins + 1 :: 2] = 1.0  # residual cos = 1: residual angle 0

    def load_pretrained_backbone(self) -> bool:
        """Load the ImageNet weights into an EfficientNet backbone (when ``config.pretrained``
        and the ``pretrained`` extra is installed); returns whether weights were loaded."""
        if self.config.backbone != "efficientnet_lite0" or not self.config.pretrained:
            return False
        loaded = load_pretrained_features(self.backbone)
        self.frozen_batch_norm = loaded and self.config.batch_norm == "frozen"
        return loaded

    def train(self, mode: bool = True) -> MonocularDetector:
        """Training mode, except that pretrained BatchNorm keeps its stored statistics."""
        super().train(mode)
        if mode and self.frozen_batch_norm:
            freeze_batch_norm(self.backbone)
        return self

    def forward(self, image: Float[Tensor, "B 3 H W"]) -> dict[str, Tensor]:
        """Raw head outputs, each (B, channels, H / 4, W / 4); H and W multiples of 32."""
        features = self.neck(self.backbone(image))
        return {name: head(features) for name, head in self.heads.items()}
