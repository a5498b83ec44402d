"""Options of the pose network: its unsupervised training (`PoseLossConfig`, `PoseTrainConfig`) and its use
as the `sfm` pose source (`SfMConfig`).

Torch-free, so the command lines read their defaults and check options without loading torch.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping, Optional

from mvss_geo.errors import ConfigError

#: (width, height) the pose network sees by default
DEFAULT_SIZE = (320, 240)

#: keyframe stride of `track` without a checkpoint's recommendation (docs/sfm.md, "Defaults and why")
DEFAULT_KEYFRAME_STRIDE = 8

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


def parse_size(value: Any, name: str = "size") -> Optional[tuple[int, int]]:
    """A (width, height) option given as a pair or as "WxH" / "W,H" text; None when not given."""
    if not value:
        return None
    try:
        parts = value.lower().replace("x", ",").split(",") if isinstance(value, str) else value
        size = tuple(int(v) for v in parts)
    except (TypeError, ValueError):
        size = ()
    if len(size) != 2 or min(size) < 1:
        raise ConfigError(f"sfm pose source: {name} must be (width, height) or 'WxH', got {value!r}")
    return size


@dataclass
class SfMConfig:
    """Options of the `sfm` pose source, one set wherever the network is used: `odometry run --backend sfm
    -o KEY=VALUE`, `mvss adapt --pose sfm -o KEY=VALUE`, `mvss compare -o sfm:KEY=VALUE`.

    Attributes:
        weights: checkpoint of `mvss train-pose` / `mvss export-pose` (None: a fresh network initialised
            from `seed`, which needs training: `self_train_steps` > 0, or the adaptation's joint L_pose).
        size: (width, height) the network runs at (None: the checkpoint's training size, else 320x240).
        max_translation_m, max_rotation_rad: forward-backward thresholds (paper / MVSS code: 0.05 m, 0.1 rad).
        keyframe_stride: `track` registers each frame to the last keyframe (every s-th frame) instead of
            the previous frame (None: the checkpoint's recommendation, config["track"], else 8; the
            adaptation, which trains the network further, tracks the adapted network at 8).
        batch_size: pairs per network call in `track`.
        refine_steps: test-time photometric refinement iterations per pair (0: the network alone).
        refine_lr: Adam step of that refinement (metres / radians).
        self_train_steps: before use, train the network this many steps on the sequence without labels
            (L_pose with the checkpoint's loss and gaps, learning rate decayed to 0 by a cosine), starting
            from the given weights; 0: use the weights as given. Odometry: before each `track`;
            adaptation: once, on the first sequence, before the joint training.
        self_train_lr: peak learning rate of that training (None: the checkpoint's, else 2e-4).
        self_train_max_gap: largest frame gap of its pairs (None: the checkpoint's, else 10; in the
            adaptation at least its pair gap, which a network trained on shorter gaps estimates poorly).
        photometric: "l1" or "ssim" for the self-training and the adaptation's joint L_pose (None: the
            checkpoint's loss).
        seed: initialisation of a fresh network and pair order of the self-training.
        threads: torch CPU threads (None: leave torch's setting; note it is process-wide).
    """

    weights: Optional[str] = None
    size: Optional[tuple[int, int]] = None
    max_translation_m: float = 0.05
    max_rotation_rad: float = 0.1
    keyframe_stride: Optional[int] = None
    batch_size: int = 16
    refine_steps: int = 0
    refine_lr: float = 2e-3
    self_train_steps: int = 0
    self_train_lr: Optional[float] = None
    self_train_max_gap: Optional[int] = None
    photometric: Optional[str] = None
    seed: int = 0
    threads: Optional[int] = None

    def __post_init__(self) -> None:
        self.size = parse_size(self.size)
        kinds = {"max_translation_m": float, "max_rotation_rad": float, "refine_lr": float, "batch_size": int,
                 "refine_steps": int, "self_train_steps": int, "seed": int, "keyframe_stride": int,
                 "self_train_lr": float, "self_train_max_gap": int, "threads": int}
        for name, kind in kinds.items():
            value = getattr(self, name)
            if value is None:
                continue
            try:
                setattr(self, name, kind(value))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"sfm pose source: {name} must be a number, got {value!r}") from exc
        for name, low in (("keyframe_stride", 1), ("batch_size", 1), ("refine_steps", 0), ("self_train_steps", 0),
                          ("self_train_max_gap", 1), ("threads", 1)):
            value = getattr(self, name)
            if value is not None and value < low:
                raise ConfigError(f"sfm pose source: {name} must be >= {low}, got {value}")
        if self.photometric not in (None, "l1", "ssim"):
            raise ConfigError(f"sfm pose source: photometric must be 'l1' or 'ssim', got {self.photometric!r}")
        if self.weights is not None:
            self.weights = str(self.weights)

    @classmethod
    def option_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_options(cls, options: Optional[Mapping[str, Any]]) -> "SfMConfig":
        """The config of KEY=VALUE options; an unknown key is a ConfigError naming it (and the closest known)."""
        options = dict(options or {})
        known = cls.option_names()
        unknown = [k for k in options if k not in known]
        if unknown:
            hints = [f"{k!r} (did you mean {close[0]!r}?)" if (close := difflib.get_close_matches(k, known, 1)) else repr(k)
                     for k in unknown]
            raise ConfigError(f"sfm pose source: unknown option {', '.join(hints)}; its options: {', '.join(known)}")
        return cls(**options)

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.size is not None:
            d["size"] = list(self.size)
        return d
