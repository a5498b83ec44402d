"""Options of one MVSS adaptation run; unknown keys are rejected, the effective config is saved with the run."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

from mvss_geo.errors import ConfigError

#: how the frame pairs are visited (adapt.mvss.pairs)
SCHEDULES = ("shuffled", "paper")
#: where the pseudo-labels of each view come from (see AdaptConfig.pseudo_labels)
PSEUDO_LABEL_SOURCES = ("network", "geometric", "fused", "oracle")
#: which network produces the "network" pseudo-labels and the segments fused by "fused"
TEACHERS = ("frozen", "ema", "student")

#: the paper's method (section IV-B): one online pass in video order, one pair per step, the current
#: network's own clusters as pseudo-labels, the paper's losses and learning rate
PAPER_OVERRIDES = {
    "schedule": "paper", "pairs_per_step": 1, "epochs": 1.0, "steps": None, "warmup_steps": 0,
    "lr": 1e-5, "lr_final_fraction": 1.0, "teacher": "student", "pseudo_labels": "network", "w_inter": 0.0,
    "replay_images": 0, "tune_clustering": False, "fit_passes": 1, "table_repaint": 0.0,
    "dense_background_anchors": False, "w_intra_background": 0.0, "background_ignore_above_m": 0.0,
}


@dataclass
class AdaptConfig:
    """Every knob of `adapt.mvss.trainer.adapt`. The defaults are the measured recipe (docs/adaptation.md,
    "Defaults and why"); `AdaptConfig.paper()` is the paper's single online pass."""

    # --- pose source
    pose: str = "posegraph"            # gt | posegraph | rgbd | icp | kiss | model | fusion | sfm (odometry registry)
    pose_options: dict = field(default_factory=dict)  # keyword options of the backend
    pose_check: str = "trajectory"     # validity of a pair: the trajectory's flags, or "fb" (adapt.mvss.poses)
    fb_max_translation_m: float = 0.05
    fb_max_rotation_rad: float = 0.1
    # --- pairs and schedule
    gap: int = 10                      # frames between the two views of a pair (paper: 10)
    stride: int = 1                    # frames between successive reference frames
    max_pairs_per_sequence: Optional[int] = None
    schedule: str = "shuffled"         # shuffled: the pairs of every sequence, reshuffled each epoch with the seed;
                                       # paper: one pass in video order, one sequence after the other
    pairs_per_step: int = 4            # pairs (2x images) in one optimiser step (published code: 4)
    epochs: float = 4.0                # passes over all pairs (ignored when `steps` is set)
    steps: Optional[int] = None        # optimiser steps; None: ceil(epochs * pairs / pairs_per_step)
    # --- pseudo-labels
    pseudo_labels: str = "geometric"   # network: the teacher's mean-shift clusters of each view (paper) |
                                       # geometric: table plane + 3D clustering of each view's depth |
                                       # fused: the teacher's and the geometric segments fused over the whole video
                                       # in 3D with the trajectory (mvss_geo.label_fusion) and rendered back |
                                       # oracle: the ground-truth labels (a diagnostic ceiling, NOT label-free)
    teacher: str = "frozen"            # frozen: the network as it was before adapting | ema: a mean-teacher copy |
                                       # student: the network being trained (paper)
    ema_momentum: float = 0.99         # teacher "ema" only
    fusion_rounds: int = 1             # "fused": rebuild the map from the adapted network this many times in all
    fused_segments: str = "both"       # "fused": network | geometric | both (each view adds both to one map)
    fusion_options: dict = field(default_factory=dict)  # mvss_geo.label_fusion.FusionConfig options
    background_ignore_above_m: float = 0.02  # > 0: pseudo-label background pixels this high above the view's table
                                       # plane become ignore (objects the teacher missed); paper: 0
    # --- association
    iou_threshold: float = 0.2         # lambda
    iou_direction: str = "both"        # both (paper) | rt (published code) | tr | min
    # --- losses
    w_mvss: float = 0.3
    w_dense: float = 0.3
    w_intra: float = 10.0
    w_intra_background: float = 10.0   # extra L_intra on the background pixels alone (paper: 0)
    background_intra_full_share: float = 0.8  # w_intra_background x min(1, plane share / this); 0 = constant
    w_inter: float = 10.0              # UCN's inter-cluster loss on the associated pseudo-labels (paper: 0)
    inter_delta: float = 0.5
    w_pose: float = 10.0               # sfm only
    tau: float = 0.5
    dense_anchors: int = 256
    dense_negatives: int = 256
    dense_hard_threshold: float = 0.99
    dense_background_anchors: bool = True   # background is an anchor segment of L_dense (published code; paper: no)
    intra_alpha: float = 0.02
    intra_pixels: int = 1000
    # --- after training: the adapted network's mean-shift options (kappa, merge distance, valid-depth share;
    # adapt.train_seg.TUNE_GRID) chosen by agreement with the cached pseudo-labels of the video's views
    tune_clustering: bool = True
    # --- fit: while the tuned clusters agree with the (geometric or oracle) pseudo-labels at less than
    # fit_agreement Overlap F, the network has not learnt them yet: another pass of the whole schedule
    # (fresh optimiser, warm-up and decay) from where it stands, at most fit_passes in all
    fit_passes: int = 3
    fit_agreement: float = 0.55
    # --- replay against forgetting (adapt.mvss.replay): labelled pretrain-domain images, never the video's
    replay_images: int = 4             # pretrain-domain images trained with their labels in every step (0: off)
    replay_weight: float = 2.0         # weight of their (pretraining) loss against the MVSS losses
    replay_scenes: int = 16            # pretrain scenes rendered for the replay pool (x 4 views)
    table_repaint: float = 1.0         # share of the replayed images whose table is repainted with a random texture
                                       # (adapt.mvss.repaint)
    # --- optimiser: Adam, linear warm-up then cosine decay to lr * lr_final_fraction
    lr: float = 1e-3
    warmup_steps: int = 10
    lr_final_fraction: float = 0.1
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    pose_lr: Optional[float] = None    # sfm: learning rate of the pose network (None: lr)
    # --- run
    seed: int = 0
    checkpoint_every: int = 50         # steps; 0 = only at the end
    size: Optional[tuple[int, int]] = None  # network input (W, H); None: the checkpoint's segmenter size

    def __post_init__(self) -> None:
        def bad(msg: str) -> None:
            raise ConfigError(f"adapt config: {msg}")

        if self.gap < 1 or self.stride < 1:
            bad(f"gap ({self.gap}) and stride ({self.stride}) must be >= 1")
        if self.max_pairs_per_sequence is not None and self.max_pairs_per_sequence < 1:
            bad(f"max_pairs_per_sequence must be >= 1 (or None for all), got {self.max_pairs_per_sequence}")
        for name, value, allowed in (("schedule", self.schedule, SCHEDULES),
                                     ("pseudo_labels", self.pseudo_labels, PSEUDO_LABEL_SOURCES),
                                     ("teacher", self.teacher, TEACHERS),
                                     ("fused_segments", self.fused_segments, ("network", "geometric", "both")),
                                     ("iou_direction", self.iou_direction, ("both", "rt", "tr", "min")),
                                     ("pose_check", self.pose_check, ("trajectory", "fb"))):
            if value not in allowed:
                bad(f"{name} must be one of {list(allowed)}, got {value!r}")
        if self.pairs_per_step < 1:
            bad(f"pairs_per_step must be >= 1, got {self.pairs_per_step}")
        if self.steps is not None and self.steps < 1:
            bad(f"steps must be >= 1 (or None: from epochs), got {self.steps}")
        if not self.epochs > 0:
            bad(f"epochs must be > 0, got {self.epochs}")
        if self.fit_passes < 1 or not 0.0 <= self.fit_agreement <= 1.0:
            bad(f"fit_passes must be >= 1 and fit_agreement in [0, 1], got {self.fit_passes}, {self.fit_agreement}")
        if self.replay_images < 0 or self.replay_weight < 0 or self.replay_scenes < 1:
            bad(f"replay_images ({self.replay_images}) and replay_weight ({self.replay_weight}) must be >= 0, "
                f"replay_scenes ({self.replay_scenes}) >= 1")
        if not 0.0 <= self.table_repaint <= 1.0:
            bad(f"table_repaint must be in [0, 1], got {self.table_repaint}")
        if self.fusion_rounds < 1:
            bad(f"fusion_rounds must be >= 1, got {self.fusion_rounds}")
        if self.w_intra_background < 0 or self.background_ignore_above_m < 0:
            bad(f"w_intra_background ({self.w_intra_background}) and background_ignore_above_m "
                f"({self.background_ignore_above_m}) must be >= 0")
        if not 0.0 <= self.ema_momentum < 1.0:
            bad(f"ema_momentum must be in [0, 1), got {self.ema_momentum}")
        if not self.lr > 0 or self.warmup_steps < 0 or not 0 < self.lr_final_fraction <= 1:
            bad(f"lr ({self.lr}) must be > 0, warmup_steps ({self.warmup_steps}) >= 0 and lr_final_fraction "
                f"({self.lr_final_fraction}) in (0, 1]")
        self.betas = tuple(self.betas)
        if self.size is not None:
            self.size = (int(self.size[0]), int(self.size[1]))

    @classmethod
    def paper(cls, **changes: Any) -> "AdaptConfig":
        """The paper's method as published (section IV-B, REFERENCE.md section 3), plus `changes`."""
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
