"""Options of the pose network's unsupervised training: `PoseLossConfig` (L_pose) and `PoseTrainConfig`.

Torch-free, so the command line reads its defaults without loading torch.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Optional

from mvss_geo.errors import ConfigError

#: (width, height) the pose network sees by default
DEFAULT_SIZE = (320, 240)

#: learning-rate schedules of PoseTrainConfig.lr_schedule
LR_SCHEDULES = ("constant", "cosine")


@dataclass
class PoseLossConfig:
    """Options of L_pose. Defaults: the paper's loss (L1, explainability on, 4 scales, no auto-mask).

    Attributes:
        photometric: "l1" (paper) or "ssim" (0.85 SSIM + 0.15 L1).
        lambda_e: weight of the explainability regulariser (paper 0.2).
        use_exp: weight the photometric error with the predicted masks (paper: yes).
        auto_mask: Monodepth2 auto-masking of pixels the identity warp already explains.
        scales: how many of the 4 scales to use (finest first).
        min_depth_valid: fraction of valid depth pixels a downsampled pixel needs to keep a depth.
        depth_weight: weight of the geometric consistency term (0: the paper, no reference depth used).
    """

    photometric: str = "l1"
    lambda_e: float = 0.2
    use_exp: bool = True
    auto_mask: bool = False
    scales: int = 4
    min_depth_valid: float = 0.5
    depth_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.photometric not in ("l1", "ssim"):
            raise ValueError(f"photometric must be 'l1' or 'ssim', got {self.photometric!r}")
        if not 1 <= self.scales <= 4:
            raise ValueError(f"scales must be 1..4, got {self.scales}")
        if not self.depth_weight >= 0:
            raise ValueError(f"depth_weight must be >= 0, got {self.depth_weight}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PoseTrainConfig:
    """Pose pretraining options.

    Attributes:
        size: (width, height) the network sees.
        steps: total optimiser steps (a resumed run continues up to this number).
        batch_size: (target, reference) pairs per step.
        lr: Adam learning rate (SfMLearner: 2e-4; the paper's joint adaptation: 1e-5).
        lr_schedule: "constant" (SfMLearner) or "cosine" (from lr down to 0 at `steps`, so the last
            weights are a settled point rather than one noisy iterate).
        min_gap, max_gap: frame gaps of the pairs, both orders (target before and after the reference).
        seed: initialisation and pair order.
        rotation: "euler" (published code) or "axisangle".
        pivot: "none" (SfMLearner's translation) or "depth" (rotation about the target's median-depth
            point on the optical axis; adapt.pose.network).
        symmetric: antisymmetric pose output (swapping the images negates it; adapt.pose.network).
        output_exp: train the explainability decoder (needed for the paper's loss).
        loss: PoseLossConfig.
        checkpoint_every: steps between checkpoints (and one at the end; <= 0: only at the end).
        max_frames: use only the first `max_frames` frames of each sequence (None: all).
    """

    size: tuple[int, int] = DEFAULT_SIZE
    steps: int = 2000
    batch_size: int = 4
    lr: float = 2e-4
    lr_schedule: str = "constant"
    min_gap: int = 1
    max_gap: int = 10
    seed: int = 0
    rotation: str = "euler"
    pivot: str = "none"
    symmetric: bool = False
    output_exp: bool = True
    loss: PoseLossConfig = field(default_factory=PoseLossConfig)
    checkpoint_every: int = 250
    max_frames: Optional[int] = None

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")

    def lr_at(self, step: int) -> float:
        """Learning rate of optimiser step `step` (0-based; stateless, so a resumed run continues the schedule)."""
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, self.steps) / max(self.steps, 1)))
        return self.lr

    def to_dict(self) -> dict:
        d = asdict(self)
        d["size"] = list(self.size)
        return d
