"""Tracking-loss checks and the frame-to-frame tracking loop shared by the backends.

A frame whose pose cannot be measured (no valid depth, fitness too low, a jump
larger than a camera can make between two frames, a failed solve) keeps the
constant-velocity prediction and is flagged with the reason; tracking resumes on
the next good frame. Nothing is ever silently turned into an identity pose.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from mvss_geo.errors import ConfigError, TrackingError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import pose_difference, se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.prep import PreparedFrame, prepare

log = logging.getLogger(__name__)


def _short(exc: Exception) -> str:
    """Open3D error text without its ANSI colours and source location."""
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    return text.split(": ")[-1] if "Open3D Error" in text else text


def invalid(reason: str, fitness: float = float("nan")) -> RelativePose:
    """A RelativePose that carries no estimate (NaN matrix) and says why."""
    return RelativePose(np.full((4, 4), np.nan), valid=False, fitness=fitness, information=None, reason=reason)


@dataclass
class LossCriteria:
    """When a registration result is not trusted (per frame pair).

    Attributes:
        min_valid_fraction: least share of valid depth pixels in either frame.
        min_fitness: least backend fitness (inlier share) of a registration.
        max_translation_m / max_rotation_rad: largest believable motion between the
            two frames registered (a 'huge jump' beyond it is a failure); for
            non-consecutive frames the bounds are multiplied by the frame gap.
        max_model_deviation_m / max_model_deviation_rad: largest believable difference between a
            registration and the constant-velocity prediction, per frame since the last well-tracked
            one (see `motion_disagreement`); 0 turns the check off.
        min_conditioning: depth-only backends (`kiss`, point-to-plane `icp`): a frame whose geometry
            pins down a motion less than this (`PreparedFrame.conditioning`) is tracked but flagged,
            since depth alone cannot tell how it moved along a dominant plane; 0 turns the check off.
    """

    min_valid_fraction: float = 0.05
    min_fitness: float = 0.3
    max_translation_m: float = 0.15
    max_rotation_rad: float = 0.35
    # The references' own constant-velocity prediction error, 99th percentile: 14 mm / 0.8 deg
    # (7-Scenes 0-299), 18 mm / 3.8 deg (tote, every 2nd frame); about 2.5x that.
    max_model_deviation_m: float = 0.04
    max_model_deviation_rad: float = 0.14
    # The lowest frames of the real sequences score 0.06 (tote) and 0.09 (7-Scenes kitchen); synthetic
    # tabletop views, where depth-only tracking slides, 0.002-0.036 (median 0.003-0.005).
    min_conditioning: float = 0.02

    def check(self, rel: RelativePose, gap: int = 1) -> RelativePose:
        """Return `rel` unchanged if it passes, else an invalid copy with the reason."""
        if not rel.valid:
            return rel
        T = rel.T_b_a
        if T is None or not np.all(np.isfinite(T)):
            return invalid("registration returned a non-finite pose", rel.fitness)
        if np.isfinite(rel.fitness) and rel.fitness < self.min_fitness:
            return RelativePose(T, False, rel.fitness, rel.information,
                                f"fitness too low ({rel.fitness:.2f} < {self.min_fitness:.2f})")
        dt = float(np.linalg.norm(T[:3, 3]))
        dr = pose_difference(np.eye(4), T)[1]
        g = max(1, gap)
        if dt > self.max_translation_m * g or dr > self.max_rotation_rad * g:
            return RelativePose(T, False, rel.fitness, rel.information,
                                f"huge jump ({dt * 100:.1f} cm / {np.degrees(dr):.1f} deg)")
        return rel


def join_reasons(*reasons: str) -> str:
    """The non-empty reasons why a frame is unreliable, as one message ("" when there are none)."""
    return "; ".join(r for r in reasons if r)


def weak_geometry(frame: PreparedFrame, voxel_m: float, crit: LossCriteria) -> str:
    """Why a depth-only registration of `frame` (its cloud at `voxel_m`) is not to be trusted ("" when
    its geometry constrains every motion; see `PreparedFrame.conditioning`)."""
    if crit.min_conditioning <= 0:
        return ""
    c = frame.conditioning(voxel_m)
    if c >= crit.min_conditioning:
        return ""
    return (f"too little 3-D structure for depth alone (conditioning {c:.3f} < {crit.min_conditioning:.3f}: "
            "a dominant plane leaves motion along it unmeasured)")


#: start of the reason given to a registration that `motion_disagreement` rejects
MOTION_REASON = "disagrees with the motion model"


def motion_disagreement(pred: np.ndarray, T: np.ndarray, gap: int, crit: LossCriteria) -> str:
    """Why the pose `T` (world <- camera) is not believable against the motion model's prediction
    `pred` ("" when it is): a registration that lands far outside the motion a hand-held camera makes
    between `gap` frames (e.g. a frame from elsewhere in the video) passes its own checks but must
    neither become the next registration's target nor seed the next guess."""
    if crit.max_model_deviation_m <= 0 and crit.max_model_deviation_rad <= 0:
        return ""
    dt, dr = pose_difference(pred, T)
    g = max(1, gap)
    over_t = crit.max_model_deviation_m > 0 and dt > crit.max_model_deviation_m * g
    over_r = crit.max_model_deviation_rad > 0 and dr > crit.max_model_deviation_rad * g
    if over_t or over_r:
        return f"{MOTION_REASON} ({dt * 100:.1f} cm / {np.degrees(dr):.1f} deg from the prediction)"
    return ""


def confirmed_jump(T_cur: np.ndarray, T_suspect: Optional[np.ndarray], rel_to_suspect: RelativePose,
                   tol_m: float = 0.02, tol_rad: float = 0.05) -> bool:
    """True when the previous frame's rejected measurement `T_suspect` and this frame's registration
    against it (`rel_to_suspect`, T_suspect_cur) put this frame where `T_cur` does: two frames agree on
    a motion the model did not predict, so the camera really moved there."""
    if T_suspect is None or not rel_to_suspect.valid:
        return False
    dt, dr = pose_difference(T_suspect @ rel_to_suspect.T_b_a, T_cur)
    return dt < tol_m and dr < tol_rad


def projective_fitness(points_src: np.ndarray, T_tgt_src: np.ndarray, target: PreparedFrame,
                       max_diff_m: float = 0.03) -> float:
    """Share of source points that land inside the target image on a valid depth within
    `max_diff_m` of it (projective association): a fitness for backends that have none."""
    if len(points_src) == 0:
        return 0.0
    p = points_src @ T_tgt_src[:3, :3].T + T_tgt_src[:3, 3]
    z = p[:, 2]
    K = target.K
    h, w = target.depth_m.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(K[0, 0] * p[:, 0] / z + K[0, 2])
        v = np.round(K[1, 1] * p[:, 1] / z + K[1, 2])
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.zeros(len(p))
    d[inside] = target.depth_m[v[inside].astype(int), u[inside].astype(int)]
    ok = inside & (d > 0) & (np.abs(d - z) < max_diff_m)
    return float(np.count_nonzero(ok)) / len(p)


class TrajectoryBuilder:
    """Collects per-frame poses, flags, reasons and timings into a Trajectory."""

    def __init__(self, sequence: RGBDSequence):
        self.sequence = sequence
        self.T: list[np.ndarray] = []
        self.valid: list[bool] = []
        self.reasons: list[str] = []
        self.ms: list[float] = []

    def add(self, T_world_cam: np.ndarray, valid: bool, reason: str, ms: float) -> None:
        if not valid:
            log.info("frame %d (%s) unreliable: %s", len(self.T), self._name(len(self.T)), reason)
        self.T.append(np.asarray(T_world_cam, dtype=np.float64))
        self.valid.append(bool(valid))
        self.reasons.append("" if valid else (reason or "unreliable"))
        self.ms.append(float(ms))

    def _name(self, i: int) -> str:
        names = self.sequence.frame_names
        return names[i] if i < len(names) else str(i)

    def build(self) -> Trajectory:
        return Trajectory(T_world_cam=np.stack(self.T), timestamps=np.asarray(self.sequence.timestamps, dtype=np.float64),
                          valid=np.array(self.valid, dtype=bool), reasons=list(self.reasons),
                          frame_names=list(self.sequence.frame_names), ms_per_frame=np.array(self.ms))


def initial_pose(sequence: RGBDSequence) -> np.ndarray:
    """Pose of the first frame: its ground truth if the dataset has one, else the identity."""
    gt = sequence.gt_poses
    if gt is not None and len(gt) and np.all(np.isfinite(gt[0])):
        return orthonormalize(gt[0])
    return np.eye(4)


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """Nearest rigid transform (rotation projected by SVD, last row [0 0 0 1]).

    Dataset poses are often stored with a few digits only (7-Scenes: a 1e-4-level
    scale error in R) and Open3D results carry float32 rounding; `se3_inv` of such a
    matrix is not its inverse, and relative initial guesses computed as
    inv(T_ref) @ T_pred then grow the error threefold per frame until tracking
    diverges. Every pose composed here goes through this function.
    """
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


def input_problems(prev: Optional[PreparedFrame], cur: PreparedFrame, t_prev: Optional[float], t_cur: float,
                   crit: LossCriteria) -> tuple[str, str]:
    """Problems of the input frame itself: (blocking reason, warning reason).

    Blocking: no usable depth, or a depth image identical to the previous one (a stale
    sensor frame, no new measurement: the real 7-Scenes kitchen has 17 such frames in
    150-299; the frame keeps the constant-velocity prediction). Warning: the timestamp does not increase (the pose is still
    estimated, but the frame is flagged).
    """
    warn = ""
    if t_prev is not None and not t_cur > t_prev:
        warn = f"timestamp {t_cur:.6f} not after previous {t_prev:.6f}"
    if cur.valid_fraction < crit.min_valid_fraction:
        return f"no valid depth ({cur.valid_fraction * 100:.1f} % of pixels)", warn
    if prev is not None and cur.signature == prev.signature and np.array_equal(cur.depth_m, prev.depth_m):
        return "repeated frame (depth identical to the previous one: no new measurement)", warn
    return "", warn


class FrameToFrameSource(PoseSource):
    """Base of the pairwise backends: subclasses implement `_register`.

    `track` registers each frame against the last frame that was tracked well,
    starting from the constant-velocity prediction; after a failure it tries the
    most recent frame with depth (so that tracking re-anchors after a real jump).
    With `constant_velocity`, a result far from the prediction (`motion_disagreement`)
    is flagged and not tracked on, unless the next frame confirms it (`confirmed_jump`).

    Args:
        downsample: integer image shrink factor applied before registration (K scaled).
        depth_max: depth clipping in metres.
        constant_velocity: initialise each registration with the previous motion.
        criteria: LossCriteria (or a dict of its fields).
    """

    #: the voxel (m) of a depth-only backend's registration cloud, whose frames get the `weak_geometry`
    #: check while tracking; None for backends that also use colour
    geometry_voxel_m: Optional[float] = None

    #: False while `track` runs: its loop never reads RelativePose.information, so backends
    #: may skip computing it (rgbd does); `register`/`estimate` callers (posegraph) get it.
    _information_needed: bool = True

    def __init__(self, downsample: int = 1, depth_max: float = 3.0, constant_velocity: bool = True,
                 criteria: Optional[LossCriteria | dict] = None):
        if int(downsample) < 1:
            raise ConfigError(f"{self.name}: downsample must be >= 1, got {downsample}")
        self.downsample = int(downsample)
        self.depth_max = float(depth_max)
        self.constant_velocity = bool(constant_velocity)
        if isinstance(criteria, dict):
            unknown = set(criteria) - set(LossCriteria.__dataclass_fields__)
            if unknown:
                raise ConfigError(f"{self.name}: unknown loss criteria {sorted(unknown)}")
            criteria = LossCriteria(**criteria)
        self.criteria = criteria or LossCriteria()

    # -- to implement
    def _register(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: np.ndarray) -> RelativePose:
        """Raw registration (T maps source into target); checks are applied by the caller."""
        raise NotImplementedError

    def _reset(self) -> None:
        """Called at the start of `track` (stateful backends clear their state here)."""

    def _on_tracked(self, frame: PreparedFrame, T_world_cam: np.ndarray) -> None:
        """Called by `track` for every frame accepted as well tracked (local models grow here)."""

    # -- shared
    def prepare(self, frame: RGBDFrame, index: int = -1) -> PreparedFrame:
        return prepare(frame, downsample=self.downsample, depth_max=self.depth_max, index=index)

    def register(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: Optional[np.ndarray] = None,
                 gap: int = 1) -> RelativePose:
        """Checked registration of prepared frames: T_target_source with validity."""
        for f, role in ((source, "source"), (target, "target")):
            if f.valid_fraction < self.criteria.min_valid_fraction:
                return invalid(f"no valid depth in {role} frame {f.name} ({f.valid_fraction * 100:.1f} %)")
        init = np.eye(4) if init_T_target_source is None else np.asarray(init_T_target_source, dtype=np.float64)
        if not np.all(np.isfinite(init)):
            init = np.eye(4)
        try:
            rel = self._register(source, target, init)
        except RuntimeError as exc:  # Open3D raises RuntimeError on degenerate systems
            return invalid(f"registration failed: {_short(exc)}")
        if rel.valid and np.all(np.isfinite(rel.T_b_a)):
            rel.T_b_a = orthonormalize(rel.T_b_a)
        return self.criteria.check(rel, gap)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        return self.register(self.prepare(frame_a), self.prepare(frame_b), init_T_b_a)

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        self._information_needed = False
        try:
            return self._track(sequence, progress)
        finally:
            self._information_needed = True

    def _track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        from tqdm import tqdm

        self._reset()
        out = TrajectoryBuilder(sequence)
        T0 = initial_pose(sequence)
        timestamps = np.asarray(sequence.timestamps, dtype=np.float64)
        good: Optional[PreparedFrame] = None  # last well-tracked frame
        last: Optional[PreparedFrame] = None  # last frame with depth (possibly flagged)
        T_good = T_last = T_prev = T0
        velocity = np.eye(4)  # T_{k-1}_k of the last good step
        prev_frame: Optional[PreparedFrame] = None
        suspect: Optional[np.ndarray] = None  # the previous frame's measured pose, if the motion check rejected it
        for i in tqdm(range(len(sequence)), disable=not progress, desc=self.name, unit="frame"):
            frame = sequence[i]
            t0 = time.perf_counter()
            cur = self.prepare(frame, i)
            block, warn = input_problems(prev_frame, cur, timestamps[i - 1] if i else None, timestamps[i], self.criteria)
            prev_frame = cur
            pred = T_prev @ velocity if self.constant_velocity else T_prev
            if i == 0:
                if block:
                    raise TrackingError(f"{sequence.name or sequence.path}: first frame {cur.name}: {block}")
                good = last = cur
                self._on_tracked(cur, T0)
                out.add(T0, not warn, warn, (time.perf_counter() - t0) * 1000)
                continue
            if block:
                T_cur = pred
                out.add(T_cur, False, join_reasons(block, warn), (time.perf_counter() - t0) * 1000)
                T_prev = T_cur
                continue
            if self.geometry_voxel_m is not None:
                warn = join_reasons(warn, weak_geometry(cur, self.geometry_voxel_m, self.criteria))
            gap = i - good.index
            rel = self.register(cur, good, se3_inv(T_good) @ pred, gap=gap)
            T_cur = orthonormalize(T_good @ rel.T_b_a) if rel.valid else pred
            if rel.valid and self.constant_velocity:
                why = motion_disagreement(pred, T_cur, gap, self.criteria)
                if why and not confirmed_jump(T_cur, suspect, self.register(cur, last, se3_inv(suspect) @ T_cur)
                                              if suspect is not None else invalid("")):
                    rel = RelativePose(rel.T_b_a, False, rel.fitness, rel.information, why)
                    measured = T_cur
            if not rel.valid and last is not good and not rel.reason.startswith(MOTION_REASON):
                rel2 = self.register(cur, last, se3_inv(T_last) @ pred, gap=i - last.index)
                if rel2.valid:
                    T2 = orthonormalize(T_last @ rel2.T_b_a)
                    why = motion_disagreement(pred, T2, gap, self.criteria) if self.constant_velocity else ""
                    if not why:
                        rel, T_cur = RelativePose(se3_inv(T_good) @ T2, True, rel2.fitness, rel2.information), T2
            suspect = None
            if rel.valid:
                velocity = se3_inv(T_prev) @ T_cur if gap == 1 else velocity
                good, T_good = cur, T_cur
                self._on_tracked(cur, T_cur)
                out.add(T_cur, not warn, warn, (time.perf_counter() - t0) * 1000)
            else:
                if rel.reason.startswith(MOTION_REASON):
                    suspect = measured
                T_cur = pred
                out.add(T_cur, False, join_reasons(rel.reason, warn), (time.perf_counter() - t0) * 1000)
            last, T_last = cur, T_cur
            T_prev = T_cur
        return out.build()
