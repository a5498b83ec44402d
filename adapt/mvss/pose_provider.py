"""What a pose provider of the MVSS trainer is: `PairPoses` gives the T_t_r of each frame pair (`PairPose`).

The providers themselves (ground truth, tracked by an odometry backend, the learned sfm network) live in
`adapt.mvss.poses` and `adapt.mvss.sfm`; both build on this module, which imports neither.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from mvss_geo.frame import RGBDFrame, RGBDSequence
from odometry.base import Trajectory


@dataclass
class PairPose:
    """T_t_r of one pair (maps points of camera r into camera t) and whether it may be used."""

    T_t_r: np.ndarray
    valid: bool
    reason: str = ""


class PairPoses:
    """Base provider: `prepare(seq_index, sequence)` once per sequence, then `pair(...)` per step."""

    name = "base"

    def __init__(self) -> None:
        self.trajectories: dict[int, Trajectory] = {}

    @property
    def needs_frames(self) -> bool:
        """Whether `pair` / `pose_loss` read the two frames (else the trajectory alone answers)."""
        return bool(self.parameters())

    def prepare(self, seq_index: int, sequence: RGBDSequence, cache_dir: Optional[Path] = None) -> None:
        """Called before the first pair of a sequence (tracking happens here)."""

    def pair(self, seq_index: int, sequence: RGBDSequence, r: int, t: int,
             frame_r: RGBDFrame, frame_t: RGBDFrame) -> PairPose:
        raise NotImplementedError

    # trainable providers override these
    def parameters(self) -> list:
        return []

    def pose_loss(self, frame_r: RGBDFrame, frame_t: RGBDFrame):
        return None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
