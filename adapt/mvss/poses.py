"""Relative poses of the MVSS frame pairs, from a pose source chosen by name (`--pose`).

- "gt": the sequence's ground-truth poses (an upper bound; needs `gt_poses`).
- geometric backends ("posegraph", "rgbd", "icp", "kiss", "model", ... anything
  `odometry.registry` knows): the whole sequence is tracked once
  (`PoseSource.track`), then each pair's T_t_r is read off the trajectory.
  Validity (`check`):
    "trajectory" (default): the pair is valid when the trajectory flags every frame
      from r to t as reliable. Free: the pose the pair uses is the tracked one, and
      the backends already reject lost frames while tracking.
    "fb": the paper's forward-backward test on the pair itself:
      `PoseSource.estimate_checked(frame_r, frame_t, init=trajectory's T_t_r)`
      (two extra registrations per pair); the pair uses the checked forward estimate.
- "sfm": the learned SfMLearner pose network (`adapt.pose`), trained jointly with
  L_pose as the paper; see `SfMPairPoses`.

A provider may carry trainable parameters (`parameters()`) and a loss
(`pose_loss(...)`) that the trainer adds with lambda_pose, and state for resume.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import numpy as np

from adapt.mvss.pose_provider import PairPose, PairPoses
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDSequence
from mvss_geo.geometry import relative_pose
from odometry.base import RelativePose, Trajectory

log = logging.getLogger(__name__)

__all__ = ["PairPose", "PairPoses", "GTPairPoses", "TrackedPairPoses", "build_pair_poses", "CHECKS"]

CHECKS = ("trajectory", "fb")


class GTPairPoses(PairPoses):
    """Ground-truth relative poses; with `ate_m` > 0 the ground truth with drift and noise scaled to
    that ATE (mvss_geo.trajectory_noise: the pose-error sweep of `mvss compare`)."""

    name = "gt"

    def __init__(self, ate_m: float = 0.0, seed: int = 0) -> None:
        super().__init__()
        self.ate_m = float(ate_m)
        self.seed = int(seed)

    def prepare(self, seq_index: int, sequence: RGBDSequence, cache_dir: Optional[Path] = None) -> None:
        gt = sequence.gt_poses
        if gt is None:
            raise DataError(f"{sequence.name or sequence.path}: --pose gt needs ground-truth poses, the sequence has none")
        valid = np.all(np.isfinite(gt.reshape(len(gt), -1)), axis=1)
        if self.ate_m > 0 and valid.all():
            from mvss_geo.trajectory_noise import perturb_trajectory

            gt = perturb_trajectory(gt, self.ate_m, seed=self.seed * 1009 + seq_index)
        self.trajectories[seq_index] = Trajectory(gt, sequence.timestamps, valid,
                                                  ["" if v else "no gt pose" for v in valid], sequence.frame_names)

    def pair(self, seq_index, sequence, r, t, frame_r, frame_t) -> PairPose:
        traj = self.trajectories[seq_index]
        if not (traj.valid[r] and traj.valid[t]):
            return PairPose(np.full((4, 4), np.nan), False, "no gt pose")
        return PairPose(relative_pose(traj.T_world_cam[r], traj.T_world_cam[t]), True)


class TrackedPairPoses(PairPoses):
    """Relative poses from a geometric pose source's trajectory (see the module docstring)."""

    def __init__(self, name: str, check: str = "trajectory", options: Optional[dict] = None,
                 max_translation_m: float = 0.05, max_rotation_rad: float = 0.1) -> None:
        super().__init__()
        if check not in CHECKS:
            raise ConfigError(f"pose check must be one of {CHECKS}, got {check!r}")
        from odometry.registry import create

        self.name = name
        self.options = dict(options or {})
        try:
            self.source = create(name, **self.options)
        except TypeError as e:  # the backend's constructor rejects a keyword: name it as a config error
            if "unexpected keyword argument" not in str(e):
                raise
            raise ConfigError(f"pose options of {name!r}: {e}; accepted: {_accepted_options(name)}") from e
        # reproducible adaptation for a seed: Open3D single-threaded while this source tracks (odometry.base);
        # tracking is a small share of an adaptation step
        self.source.open3d_threads = 1
        self.check = check
        self.max_translation_m = max_translation_m
        self.max_rotation_rad = max_rotation_rad

    @property
    def needs_frames(self) -> bool:
        return self.check == "fb"     # the forward-backward test re-registers the two frames

    def prepare(self, seq_index: int, sequence: RGBDSequence, cache_dir: Optional[Path] = None) -> None:
        cached = None
        if cache_dir is not None:
            import hashlib
            import json

            what = [sequence.name, str(sequence.path), len(sequence), self.options]
            if getattr(sequence, "fills_depth_gaps", False):   # other depth: another trajectory
                what.append("depth gaps filled")
            key = hashlib.sha1(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:10]
            cached = Path(cache_dir) / f"trajectory_{seq_index:03d}_{self.name}_{key}.npz"
        if cached is not None and cached.is_file():
            self.trajectories[seq_index] = load_trajectory(cached)
            return
        traj = self.source.track(sequence, progress=False)
        self.trajectories[seq_index] = traj
        if cached is not None:
            save_trajectory(cached, traj)

    def pair(self, seq_index, sequence, r, t, frame_r, frame_t) -> PairPose:
        traj = self.trajectories[seq_index]
        T_t_r = traj.relative(r, t)
        bad = [i for i in range(r, t + 1) if not traj.valid[i]]
        if self.check == "trajectory":
            if bad:
                reason = traj.reasons[bad[0]] if bad[0] < len(traj.reasons) else "unreliable"
                return PairPose(T_t_r, False, f"frame {bad[0]}: {reason or 'unreliable'}")
            return PairPose(T_t_r, bool(np.all(np.isfinite(T_t_r))))
        rel: RelativePose = self.source.estimate_checked(
            frame_r, frame_t, T_t_r if np.all(np.isfinite(T_t_r)) else None,
            self.max_translation_m, self.max_rotation_rad)
        return PairPose(rel.T_b_a, bool(rel.valid and np.all(np.isfinite(rel.T_b_a))), rel.reason)


def save_trajectory(path: Path, traj: Trajectory) -> None:
    import io

    from mvss_geo.io_utils import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, T_world_cam=traj.T_world_cam, timestamps=traj.timestamps, valid=traj.valid,
             reasons=np.array(list(traj.reasons) or [""] * len(traj), dtype=str),
             ms_per_frame=np.asarray(traj.ms_per_frame, dtype=np.float64))
    atomic_write_bytes(path, buf.getvalue())


def load_trajectory(path: Path) -> Trajectory:
    with np.load(path) as z:
        return Trajectory(z["T_world_cam"], z["timestamps"], z["valid"].astype(bool),
                          [str(s) for s in z["reasons"]], [], z["ms_per_frame"])


def _accepted_options(name: str) -> str:
    """The keyword options backend `name` takes, for error messages."""
    from odometry.registry import backend_options

    names = backend_options(name)
    return "?" if names is None else (", ".join(names) or "none")


def build_pair_poses(name: str, check: str = "trajectory", options: Optional[dict] = None, **kwargs) -> PairPoses:
    """The provider for `--pose NAME`."""
    if name == "gt":
        unknown = sorted(set(options or {}) - {"ate_m", "seed"})
        if unknown:
            raise ConfigError(f"--pose gt: unknown pose option(s) {unknown}; known: ate_m (drift + noise of this "
                              f"ATE, metres), seed")
        return GTPairPoses(**(options or {}))
    if name == "sfm":
        from adapt.mvss.sfm import SfMPairPoses

        return SfMPairPoses(check=check, options=options)
    return TrackedPairPoses(name, check, options)
