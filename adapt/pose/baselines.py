"""Trivial pose sources the learned one must beat (torch-free).

- `identity`: the camera never moves (every relative pose is the identity).
- `constvel`: constant velocity. A velocity has to come from somewhere: here it
  is the ground-truth motion between the first two frames of the sequence
  (frames 0 -> 1), applied as the same body-frame step to every later frame
  (scaled by the time gap for `estimate`). It therefore uses one GT pair, which
  the learned source does not; it is a reference, not a fair competitor.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from mvss_geo.errors import ConfigError, TrackingError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import relative_pose, scale_motion, se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory


def _first_pose(sequence: RGBDSequence) -> np.ndarray:
    gt = sequence.gt_poses
    return gt[0] if gt is not None and np.all(np.isfinite(gt[0])) else np.eye(4)


def _chain(sequence: RGBDSequence, steps: list[np.ndarray], reasons: list[str]) -> Trajectory:
    """Camera-to-world poses from per-frame steps T_{j}_{j-1} (steps[0] unused)."""
    n = len(sequence)
    poses = np.zeros((n, 4, 4))
    poses[0] = _first_pose(sequence)
    for j in range(1, n):
        poses[j] = poses[j - 1] @ se3_inv(steps[j])
    return Trajectory(T_world_cam=poses, timestamps=np.asarray(sequence.timestamps, dtype=np.float64),
                      valid=np.ones(n, dtype=bool), reasons=reasons, frame_names=list(sequence.frame_names),
                      ms_per_frame=np.zeros(n))


class IdentityPoseSource(PoseSource):
    """Every relative pose is the identity: the trajectory stays at the first pose."""

    name = "identity"

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        return RelativePose(np.eye(4), True, float("nan"))

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        if len(sequence) == 0:
            raise TrackingError(f"{sequence!r}: empty sequence")
        return _chain(sequence, [np.eye(4)] * len(sequence), [""] * len(sequence))


class ConstantVelocityPoseSource(PoseSource):
    """Repeats the ground-truth step between frames 0 and 1 of the sequence (see module docstring).

    Args:
        velocity_T: optional 4x4 step T_{1}_{0} to use instead of the ground truth;
        velocity_dt: the time it spans (seconds), for `estimate` on other gaps.
    """

    name = "constvel"

    def __init__(self, velocity_T: Optional[np.ndarray] = None, velocity_dt: float = 1.0 / 30) -> None:
        self.velocity_T = None if velocity_T is None else np.asarray(velocity_T, dtype=np.float64)
        self.velocity_dt = float(velocity_dt)

    def _step(self, dt: float) -> np.ndarray:
        if self.velocity_T is None:
            raise ConfigError("constvel: no velocity yet: call track() on a sequence with ground truth, "
                              "or pass velocity_T")
        s = dt / self.velocity_dt if self.velocity_dt > 0 else 1.0
        return scale_motion(self.velocity_T, s)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        return RelativePose(self._step(frame_b.timestamp - frame_a.timestamp), True, float("nan"))

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        n = len(sequence)
        if n == 0:
            raise TrackingError(f"{sequence!r}: empty sequence")
        gt = sequence.gt_poses
        if self.velocity_T is None:
            if gt is None or n < 2 or not (np.all(np.isfinite(gt[0])) and np.all(np.isfinite(gt[1]))):
                raise ConfigError(f"constvel: {sequence.name or sequence.path} has no ground truth for frames 0 and 1 "
                                  "to take the velocity from")
            self.velocity_T = relative_pose(gt[0], gt[1])
            ts = np.asarray(sequence.timestamps, dtype=np.float64)
            self.velocity_dt = float(ts[1] - ts[0]) if ts[1] > ts[0] else 1.0
        ts = np.asarray(sequence.timestamps, dtype=np.float64)
        steps = [np.eye(4)] + [self._step(ts[j] - ts[j - 1]) for j in range(1, n)]
        return _chain(sequence, steps, [""] * n)
