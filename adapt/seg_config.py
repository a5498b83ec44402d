"""Options of the segmentation network's supervised training (`adapt.train_seg.train_segmentation`).

Torch-free, so `mvss pretrain --help` reads its defaults without loading torch.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mvss_geo.errors import ConfigError


@dataclass
class TrainConfig:
    """Options of `train_segmentation` (stored in checkpoints; unknown keys rejected by from_dict)."""

    steps: int = 3000
    batch_size: int = 4
    lr: float = 1e-3              # UCN: 1e-5 for 16 epochs of TOD at batch 16; from scratch in minutes needs more
    lr_final_fraction: float = 0.1  # cosine decay from lr to lr * this over `steps`
    weight_decay: float = 1e-5
    seed: int = 0
    intra_weight: float = 10.0
    inter_weight: float = 10.0
    alpha: float = 0.02
    delta: float = 0.5
    max_pixels: int = 1000
    augment: bool = True          # depth noise, ellipse dropout, colour jitter, horizontal flip (UCN-style)
    strided_loss: bool = True     # losses on the network's stride-2 output (small net): ~40 % faster steps
    checkpoint_every: int = 250
    log_every: int = 50
    max_bad_steps: int = 25

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown training option(s) {sorted(unknown)}; known: {sorted(names)}")
        return cls(**d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
