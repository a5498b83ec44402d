"""Options of one MVSS adaptation run; unknown keys are rejected, the effective config is saved with the run."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

from adapt.mvss.pairs import ORDERS
from mvss_geo.errors import ConfigError


#: the options whose defaults differ from the paper, at the paper's values (AdaptConfig.paper())
PAPER_OVERRIDES = {"dense_background_anchors": False, "w_intra_background": 0.0, "background_ignore_above_m": 0.0,
                   "background_intra_full_share": 0.0}

#: where the pseudo-labels of each view come from (see AdaptConfig.pseudo_labels)
PSEUDO_LABEL_SOURCES = ("network", "geometric", "oracle")


@dataclass
class AdaptConfig:
    """Every knob of `adapt.mvss.trainer.adapt` (defaults: the paper, section IV-B, unless noted;
    `AdaptConfig.paper()` gives the paper's method exactly)."""

    # --- pose source
    pose: str = "posegraph"            # gt | posegraph | rgbd | icp | kiss | model | sfm
    pose_options: dict = field(default_factory=dict)  # keyword options of the backend
    pose_check: str = "trajectory"     # validity of a pair: "trajectory" flags or "fb" (see adapt.mvss.poses)
    fb_max_translation_m: float = 0.05
    fb_max_rotation_rad: float = 0.1
    # --- pair sampling (one online pass)
    gap: int = 10
    stride: int = 1
    max_pairs_per_sequence: Optional[int] = None
    order: str = "sequential"          # sequential (paper: one video after the other) | interleaved (round-robin)
    # --- pseudo-labels
    pseudo_labels: str = "network"     # network (paper: mean shift of the current embeddings) | geometric (plane + 3D
                                       # clustering of each view's depth, adapt/mvss/pseudo.py; not in the paper) |
                                       # oracle (the frames' ground-truth labels: a diagnostic ceiling, NOT label-free)
    pseudo_label_clustering: dict = field(default_factory=dict)  # mean-shift overrides for the pseudo-labels only
    table_prior: bool = False          # segments lying mostly on the dominant plane -> background (adapt/mvss/pseudo.py)
    background_ignore_above_m: float = 0.02  # > 0: pseudo-label background pixels this high above the table plane
                                       # become ignore (objects the clustering missed); not in the paper (paper: 0).
                                       # Default measured, docs/adaptation.md "Why self-training degraded the network"
    background_ignore_both_sides: bool = False  # the same below the plane too: the background is the plane alone
    ema_teacher: float = 0.0           # > 0: pseudo-labels from an EMA ("mean teacher") copy of the network with this
                                       # momentum (not in the paper; 0 = the trained network itself, as the paper;
                                       # 1 = a frozen teacher: the network as it was before adapting)
    # --- association
    iou_threshold: float = 0.2         # lambda
    iou_direction: str = "both"        # both (paper) | rt (published code) | tr | min
    # --- losses
    w_mvss: float = 0.3
    w_dense: float = 0.3
    w_intra: float = 10.0
    w_intra_background: float = 10.0   # extra L_intra on the background pixels alone: keeps the table one compact
                                       # cluster (not in the paper: 0; measured default, docs/adaptation.md)
    background_intra_full_share: float = 0.8  # > 0: w_intra_background is scaled by min(1, s / this), s = the
                                       # pair's mean share of pixels on the dominant plane (table-top views keep the
                                       # full weight, views that are mostly not table get less); 0 = constant weight.
                                       # Not in the paper; measured default (docs/adaptation.md, fourth session)
    w_inter: float = 0.0               # UCN inter-cluster loss on the associated pseudo-labels (the paper: off)
    inter_delta: float = 0.5
    w_pose: float = 10.0               # sfm only
    tau: float = 0.5
    dense_anchors: int = 256
    dense_negatives: int = 256
    dense_hard_threshold: float = 0.99
    dense_per_anchor_negatives: bool = False  # True: ReCo's anchors x negatives keys (slower, same expectation)
    dense_background_anchors: bool = True   # background is an anchor segment of L_dense too, as the published code
                                            # (paper eq. 7 / REFERENCE.md: objects only = False); measured default
    mvss_background_pair: bool = False  # the two backgrounds are a positive pair in L_mvss (published code; measured
                                        # worse here, docs/adaptation.md)
    intra_alpha: float = 0.02
    intra_pixels: int = 1000
    # --- optimiser
    lr: float = 1e-5                   # measured best of 1e-5..1e-3 for the small network; docs/adaptation.md
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    pose_lr: Optional[float] = None    # sfm: learning rate of the pose network (None: lr)
    # --- run
    seed: int = 0
    checkpoint_every: int = 50         # steps; 0 = only at the end
    size: Optional[tuple[int, int]] = None  # network input (W, H); None: the checkpoint's segmenter size

    def __post_init__(self) -> None:
        if self.gap < 1 or self.stride < 1:
            raise ConfigError(f"adapt config: gap ({self.gap}) and stride ({self.stride}) must be >= 1")
        if self.iou_direction not in ("both", "rt", "tr", "min"):
            raise ConfigError(f"adapt config: iou_direction must be both|rt|tr|min, got {self.iou_direction!r}")
        if self.order not in ORDERS:
            raise ConfigError(f"adapt config: order must be one of {list(ORDERS)}, got {self.order!r}")
        if self.pseudo_labels not in PSEUDO_LABEL_SOURCES:
            raise ConfigError(f"adapt config: pseudo_labels must be one of {list(PSEUDO_LABEL_SOURCES)}, "
                              f"got {self.pseudo_labels!r}")
        if self.pose_check not in ("trajectory", "fb"):
            raise ConfigError(f"adapt config: pose_check must be trajectory|fb, got {self.pose_check!r}")
        if self.w_intra_background < 0 or self.background_ignore_above_m < 0:
            raise ConfigError(f"adapt config: w_intra_background ({self.w_intra_background}) and "
                              f"background_ignore_above_m ({self.background_ignore_above_m}) must be >= 0")
        if not 0.0 <= self.ema_teacher <= 1.0:
            raise ConfigError(f"adapt config: ema_teacher must be in [0, 1], got {self.ema_teacher}")
        if not self.lr > 0:
            raise ConfigError(f"adapt config: lr must be > 0, got {self.lr}")
        self.betas = tuple(self.betas)
        if self.size is not None:
            self.size = (int(self.size[0]), int(self.size[1]))

    @classmethod
    def paper(cls, **changes: Any) -> "AdaptConfig":
        """The paper's method as published (section IV-B, REFERENCE.md section 3): the defaults without
        this repository's background terms (`PAPER_OVERRIDES`), plus `changes`."""
        return cls.from_dict({**cls().to_dict(), **PAPER_OVERRIDES, **changes})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AdaptConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"adapt config: unknown option(s) {unknown}; known: {sorted(names)}")
        return cls(**d)

    def replace(self, **changes: Any) -> "AdaptConfig":
        return self.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        d["size"] = None if self.size is None else list(self.size)
        return d
