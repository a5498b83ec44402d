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

from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import scale_motion, se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.prep import PreparedFrame, prepare
from odometry.registry import register
from odometry.tracking import (LossCriteria, TrajectoryBuilder, initial_pose, input_problems, invalid, orthonormalize,
                               join_reasons, projective_fitness, weak_geometry)


def kiss_config(voxel_size: float, max_range: float = 4.0, min_range: float = 0.2,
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
        voxel_size: map voxel (m), or None: `voxel_per_depth` x the median depth of the first frame
            (KISS-ICP's own rule scales the voxel with the sensor's range, max_range / 100; for a depth
            camera the scene's depth is the range that matters: ~5 cm on a kitchen 2 m away, ~1 cm on a
            tote 0.4 m away). The registered points are subsampled at 1.5x the voxel.
        voxel_per_depth: the factor of that rule.
        max_range, min_range: depth range used (m).
        initial_threshold, min_motion_th: KISS adaptive-threshold settings for small motions.
        downsample: depth shrunk by this factor first, as the mean of the valid pixels of each block
            (Kinect depth noise grows with the square of the depth: the mean halves it at 2).
        pixel_stride: then back-project every n-th pixel (KISS voxelises anyway).
        max_num_threads: KISS's registration threads (0 = all cores).
        criteria: LossCriteria (min_valid_fraction, max jump, and a projective fitness of at least
            0.1: correct registrations on sparse close-range depth score 0.2-0.3); frames whose geometry
            scores below its `min_conditioning` are tracked and flagged (depth alone cannot fix them).
    """

    def __init__(self, voxel_size: Optional[float] = None, voxel_per_depth: float = 0.025, max_range: float = 4.0,
                 min_range: float = 0.2, initial_threshold: float = 0.1, min_motion_th: float = 0.005,
                 downsample: int = 2, pixel_stride: int = 1, max_num_threads: int = 0,
                 criteria: Optional[LossCriteria | dict] = None):
        if voxel_size is not None and not voxel_size > 0:
            raise ConfigError(f"kiss: voxel_size must be > 0 or None, got {voxel_size}")
        if not voxel_per_depth > 0 or int(downsample) < 1 or int(pixel_stride) < 1:
            raise ConfigError("kiss: voxel_per_depth must be > 0, downsample and pixel_stride >= 1")
        self.voxel_size = None if voxel_size is None else float(voxel_size)
        self.voxel_per_depth = float(voxel_per_depth)
        self._kiss_args = dict(max_range=max_range, min_range=min_range, initial_threshold=initial_threshold,
                               min_motion_th=min_motion_th, max_num_threads=max_num_threads)
        self.pixel_stride = int(pixel_stride)
        self.downsample = int(downsample)
        self.max_range = float(max_range)
        if isinstance(criteria, dict):
            criteria = LossCriteria(**{"min_fitness": 0.1, **criteria})
        self.criteria = criteria or LossCriteria(min_fitness=0.1)

    # Fitness here is projective (share of registered points that agree with the last
    # good frame's depth within 3 cm), see odometry.tracking.projective_fitness.

    def voxel_for(self, frame: PreparedFrame) -> float:
        """The map voxel used for a sequence whose first frame is `frame`."""
        if self.voxel_size is not None:
            return self.voxel_size
        d = frame.depth_m[frame.depth_m > 0]
        return float(np.clip(self.voxel_per_depth * np.median(d), 0.005, 0.2)) if d.size else 0.05

    def _new(self, first: PreparedFrame):
        from kiss_icp.kiss_icp import KissICP

        return KissICP(kiss_config(self.voxel_for(first), **self._kiss_args))

    def prepare(self, frame: RGBDFrame, index: int = -1) -> PreparedFrame:
        return prepare(frame, downsample=self.downsample, depth_max=self.max_range, index=index)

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
        kiss = self._new(pa)
        self._step(kiss, pa.points(self.pixel_stride))
        if init_T_b_a is not None:
            kiss.last_delta = se3_inv(np.asarray(init_T_b_a, dtype=np.float64))
        pose, reason = self._step(kiss, pb.points(self.pixel_stride), reference=(pa, np.eye(4)))
        if reason:
            return invalid(reason)
        return RelativePose(orthonormalize(se3_inv(pose)), True)

    def tracker(self) -> "KissTracker":
        """A stateful frame-by-frame tracker (used by `track`)."""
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
            if i and not block and not reason:  # KISS registers the points subsampled at 1.5 voxels
                voxel = tr.kiss.config.mapping.voxel_size
                warn = join_reasons(warn, weak_geometry(cur, 1.5 * voxel, self.criteria))
            T = orthonormalize(T0 @ pose)
            msg = join_reasons(reason, warn)
            out.add(T, not msg, msg, (time.perf_counter() - t0) * 1000)
        return out.build()


class KissTracker:
    """KISS-ICP state over one sequence: `step(frame, block)` -> (pose in the first frame's
    coordinates, failure reason). `block` is an input problem found by the caller
    ("" for none); such frames get the constant-velocity prediction."""

    def __init__(self, source: KissOdometry):
        self.source = source
        self.kiss = None  # made on the first frame (its voxel follows that frame's depth)
        self.index = -1
        self.last_good = 0
        self.good = None

    def step(self, cur: PreparedFrame, block: str = "") -> tuple[np.ndarray, str]:
        if self.kiss is None:
            self.kiss = self.source._new(cur)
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
