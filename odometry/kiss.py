"""`kiss`: KISS-ICP (point-to-point ICP against a voxel-hash local map) on back-projected depth.

KISS-ICP is made for LiDAR; for a depth camera its ranges, voxel size and
adaptive-threshold bounds are set here (REFERENCE section 6). Its steps are run
one by one (predict, register, check, update) so that a failed frame is flagged
and kept out of the local map instead of corrupting it.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import scale_motion, se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.prep import PreparedFrame, prepare
from odometry.registry import register
from odometry.tracking import (LossCriteria, TrajectoryBuilder, initial_pose, input_problems, invalid, orthonormalize,
                               projective_fitness)


def kiss_config(voxel_size: float = 0.05, max_range: float = 4.0, min_range: float = 0.2,
                initial_threshold: float = 0.1, min_motion_th: float = 0.005, max_points_per_voxel: int = 20,
                max_num_threads: int = 0):
    """A KISSConfig for a depth camera (deskew off; voxel size must be set when built in code)."""
    from kiss_icp.config import KISSConfig

    cfg = KISSConfig()
    cfg.data.max_range = max_range
    cfg.data.min_range = min_range
    cfg.data.deskew = False
    cfg.mapping.voxel_size = voxel_size
    cfg.mapping.max_points_per_voxel = max_points_per_voxel
    cfg.adaptive_threshold.initial_threshold = initial_threshold
    cfg.adaptive_threshold.min_motion_th = min_motion_th
    cfg.registration.max_num_threads = max_num_threads
    return cfg


@register("kiss")
class KissOdometry(PoseSource):
    """KISS-ICP on depth clouds.

    Args:
        voxel_size: map voxel (m); the registered points are subsampled at 1.5x this.
        max_range, min_range: depth range used (m).
        initial_threshold, min_motion_th: KISS adaptive-threshold settings for small motions.
        pixel_stride: back-project every n-th pixel (KISS voxelises anyway).
        criteria: LossCriteria (min_valid_fraction, max jump; KISS has no fitness).
    """

    def __init__(self, voxel_size: float = 0.05, max_range: float = 4.0, min_range: float = 0.2,
                 initial_threshold: float = 0.1, min_motion_th: float = 0.005, pixel_stride: int = 2,
                 max_num_threads: int = 0, criteria: Optional[LossCriteria | dict] = None):
        self.config = kiss_config(voxel_size, max_range, min_range, initial_threshold, min_motion_th,
                                  max_num_threads=max_num_threads)
        self.pixel_stride = int(pixel_stride)
        self.max_range = float(max_range)
        self.criteria = LossCriteria(**criteria) if isinstance(criteria, dict) else (criteria or LossCriteria())

    # Fitness here is projective (share of registered points that agree with the last
    # good frame's depth within 3 cm), see odometry.tracking.projective_fitness.

    def _new(self):
        from kiss_icp.kiss_icp import KissICP

        return KissICP(self.config)

    def prepare(self, frame: RGBDFrame, index: int = -1) -> PreparedFrame:
        return prepare(frame, downsample=1, depth_max=self.max_range, index=index)

    def _step(self, kiss, points: np.ndarray, check_gap: int = 1, reference: Optional[tuple] = None
              ) -> tuple[np.ndarray, str]:
        """One KISS step; the map is updated only when the result passes the checks.

        `reference` = (PreparedFrame, its pose in this KissICP's world): the result's
        projective fitness against it must reach `criteria.min_fitness` (KISS has none).

        Returns the new pose (world <- sensor of this KissICP) and a failure reason ("" if fine).
        """
        frame = kiss.preprocessor.preprocess(points, np.zeros(len(points)), kiss.last_delta)
        source, frame_down = kiss.voxelize(frame)
        if len(source) < 50:
            return kiss.last_pose @ kiss.last_delta, f"too few points ({len(source)})"
        sigma = kiss.adaptive_threshold.get_threshold()
        guess = kiss.last_pose @ kiss.last_delta
        if kiss.local_map.empty():
            new_pose = guess
        else:
            new_pose = kiss.registration.align_points_to_map(points=source, voxel_map=kiss.local_map,
                                                             initial_guess=guess, max_correspondance_distance=3 * sigma,
                                                             kernel=sigma)
        step = se3_inv(kiss.last_pose) @ new_pose
        fitness = float("nan")
        if reference is not None:
            ref, T_w_ref = reference
            fitness = projective_fitness(source, se3_inv(T_w_ref) @ new_pose, ref)
        chk = self.criteria.check(RelativePose(step, True, fitness), check_gap)
        if not chk.valid:
            return guess, chk.reason
        kiss.adaptive_threshold.update_model_deviation(se3_inv(guess) @ new_pose)
        kiss.local_map.update(frame_down, new_pose)
        kiss.last_delta = step
        kiss.last_pose = new_pose
        return new_pose, ""

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        pa, pb = self.prepare(frame_a), self.prepare(frame_b)
        for f in (pa, pb):
            if f.valid_fraction < self.criteria.min_valid_fraction:
                return invalid(f"no valid depth in frame {f.name} ({f.valid_fraction * 100:.1f} %)")
        kiss = self._new()
        self._step(kiss, pa.points(self.pixel_stride))
        if init_T_b_a is not None:
            kiss.last_delta = se3_inv(np.asarray(init_T_b_a, dtype=np.float64))
        pose, reason = self._step(kiss, pb.points(self.pixel_stride), reference=(pa, np.eye(4)))
        if reason:
            return invalid(reason)
        return RelativePose(orthonormalize(se3_inv(pose)), True)

    def tracker(self) -> "KissTracker":
        """A stateful frame-by-frame tracker (used by `track` and by `posegraph`'s anchor)."""
        return KissTracker(self)

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        from tqdm import tqdm

        out = TrajectoryBuilder(sequence)
        T0 = initial_pose(sequence)
        ts = np.asarray(sequence.timestamps, dtype=np.float64)
        tr = self.tracker()
        prev = None
        for i in tqdm(range(len(sequence)), disable=not progress, desc=self.name, unit="frame"):
            t0 = time.perf_counter()
            cur = self.prepare(sequence[i], i)
            block, warn = input_problems(prev, cur, ts[i - 1] if i else None, ts[i], self.criteria)
            prev = cur
            if i == 0 and block:
                from mvss_geo.errors import TrackingError

                raise TrackingError(f"{sequence.name or sequence.path}: first frame {cur.name}: {block}")
            pose, reason = tr.step(cur, block)
            T = orthonormalize(T0 @ pose)
            msg = "; ".join(r for r in (reason, warn) if r)
            out.add(T, not msg, msg, (time.perf_counter() - t0) * 1000)
        return out.build()


class KissTracker:
    """KISS-ICP state over one sequence: `step(frame, block)` -> (pose in the first frame's
    coordinates, failure reason). `block` is an input problem found by the caller
    ("" for none); such frames get the constant-velocity prediction."""

    def __init__(self, source: KissOdometry):
        self.source = source
        self.kiss = source._new()
        self.index = -1
        self.last_good = 0
        self.good = None

    def step(self, cur: PreparedFrame, block: str = "") -> tuple[np.ndarray, str]:
        kiss = self.kiss
        self.index += 1
        i = self.index
        if i == 0:
            self.good = (cur, np.eye(4))
            pose, reason = self.source._step(kiss, cur.points(self.source.pixel_stride))
            return pose, block
        gap = max(1, i - self.last_good)
        velocity = kiss.last_delta  # per-frame motion of the last good step
        if block:
            return kiss.last_pose @ np.linalg.matrix_power(velocity, gap), block
        kiss.last_delta = np.linalg.matrix_power(velocity, gap)  # predict over skipped frames
        pose, reason = self.source._step(kiss, cur.points(self.source.pixel_stride), gap, reference=self.good)
        if reason:
            kiss.last_delta = velocity
        else:
            if gap > 1:
                kiss.last_delta = scale_motion(kiss.last_delta, 1.0 / gap)
            self.last_good = i
            self.good = (cur, pose)
        return pose, reason
