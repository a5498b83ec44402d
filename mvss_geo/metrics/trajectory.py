"""Trajectory metrics: timestamp association, Umeyama alignment, ATE and RPE.

Implemented here (evo is only the test oracle) and matching `evo_ape tum REF EST -a` /
`-as` and `evo_rpe ... --delta D --delta_unit f`:
- association: the trajectory with fewer poses drives; each of its stamps takes the nearest stamp
  of the other within `max_diff` (evo `sync.associate_trajectories`, nearest_time);
- alignment: Umeyama (1991) least squares of positions, SE(3) or Sim(3) (est -> ref);
- ATE: statistics of ||p_ref - (s R p_est + t)||;
- RPE: E_i = inv(inv(Q_i) Q_{i+d}) inv(P_i) P_{i+d} over pairs (0, d), (d, 2d), ..., on poses whose
  rotations are first projected to the nearest rotation (SVD), as evo's TUM quaternions are: a reference
  stored with few digits (7-Scenes, det R = 0.99986) otherwise reads ~1 deg per frame from the rounding.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
from scipy.spatial.transform import Rotation

from mvss_geo.errors import TrajectoryError
from mvss_geo.geometry import se3_inv

#: a trajectory argument: a TUM file, (timestamps (N,), poses N x 4 x 4), or poses N x 4 x 4 / positions N x 3
TrajectoryLike = Union[str, Path, tuple, np.ndarray]
ALIGNMENTS = ("se3", "sim3", "none")


@dataclass
class Stats:
    """Summary statistics of a vector of errors (std is the population std, as numpy/evo)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, e: np.ndarray) -> "Stats":
        e = np.asarray(e, dtype=np.float64)
        return cls(rmse=float(np.sqrt(np.mean(e ** 2))), mean=float(np.mean(e)), median=float(np.median(e)),
                   std=float(np.std(e)), min=float(np.min(e)), max=float(np.max(e)), n=int(e.size))

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class ATEResult:
    """Absolute trajectory error.

    Attributes:
        stats: statistics of the per-pose translation errors (metres).
        errors: (M,) per associated pose.
        timestamps: (M,) reference timestamps of the associated poses (indices where none were given).
        positions_ref, positions_est_aligned: M x 3.
        T_align: 4x4 [s R | t] applied to the estimate (identity for align="none").
        scale: s (1 unless Sim(3)).
        align: "se3", "sim3" or "none".
    """

    stats: Stats
    errors: np.ndarray
    timestamps: np.ndarray
    positions_ref: np.ndarray
    positions_est_aligned: np.ndarray
    T_align: np.ndarray
    scale: float
    align: str

    @property
    def rmse(self) -> float:
        return self.stats.rmse


@dataclass
class RPEResult:
    """Relative pose error over a frame delta: translation (metres) and rotation (degrees)."""

    trans: Stats
    rot_deg: Stats
    delta: int
    pairs: np.ndarray = field(repr=False)  # P x 2 indices into the associated poses


# ------------------------------------------------------------ association
def associate(stamps_ref: np.ndarray, stamps_est: np.ndarray, max_diff: float = 0.01,
              offset_est: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_ref, i_est) of matching timestamps, as evo's nearest-time association.

    The trajectory with fewer stamps drives (ref on a tie); each of its stamps is paired with the
    nearest stamp of the other one if within `max_diff` seconds (ties go to the earlier stamp).
    `offset_est` is added to the estimate's stamps.
    """
    a = np.asarray(stamps_ref, dtype=np.float64)
    b = np.asarray(stamps_est, dtype=np.float64) + offset_est
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    est_longer = len(b) > len(a)
    short, long_ = (a, b) if est_longer else (b, a)
    order = np.argsort(long_, kind="stable")
    ls = long_[order]
    j = np.clip(np.searchsorted(ls, short, side="right"), 0, len(ls) - 1)
    d_ub = ls[j] - short
    d_lb = np.where(j > 0, short - ls[np.maximum(j - 1, 0)], np.inf)
    take_ub = (np.abs(d_ub) <= max_diff) & (np.abs(d_ub) < d_lb)
    take_lb = ~take_ub & (d_lb <= max_diff) & (d_lb <= np.abs(d_ub))
    ok = take_ub | take_lb
    best = np.where(take_ub, j, j - 1)
    i_short = np.flatnonzero(ok)
    i_long = order[best[ok]]
    return (i_short, i_long) if est_longer else (i_long, i_short)


def _as_traj(x: TrajectoryLike, what: str) -> tuple[np.ndarray | None, np.ndarray]:
    """-> (timestamps or None, N x 4 x 4 poses); positions N x 3 become poses with identity rotation."""
    if isinstance(x, (str, Path)):
        from mvss_geo.trajectory_io import read_tum

        return read_tum(x)
    if isinstance(x, tuple):
        if len(x) != 2:
            raise TrajectoryError(f"{what}: a tuple must be (timestamps, poses)")
        t, T = x
        return np.asarray(t, dtype=np.float64).reshape(-1), _as_poses(T, what)
    return None, _as_poses(x, what)


def _as_poses(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim == 2 and T.shape[1] == 3:
        P = np.tile(np.eye(4), (len(T), 1, 1))
        P[:, :3, 3] = T
        return P
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise TrajectoryError(f"{what}: poses must be N x 4 x 4 (or positions N x 3), got {T.shape}")
    return T


def associated_poses(ref: TrajectoryLike, est: TrajectoryLike, max_diff: float = 0.01
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, ref poses, est poses), M of each, associated by time (or by index when either has no
    timestamps); pairs where either pose has a NaN are dropped."""
    t_r, T_r = _as_traj(ref, "reference")
    t_e, T_e = _as_traj(est, "estimate")
    if t_r is not None and len(t_r) != len(T_r):
        raise TrajectoryError(f"reference: {len(t_r)} timestamps for {len(T_r)} poses")
    if t_e is not None and len(t_e) != len(T_e):
        raise TrajectoryError(f"estimate: {len(t_e)} timestamps for {len(T_e)} poses")
    if t_r is None or t_e is None:
        if len(T_r) != len(T_e):
            raise TrajectoryError(f"without timestamps both trajectories need the same length, got reference "
                                  f"{len(T_r)} and estimate {len(T_e)}")
        i_r = i_e = np.arange(len(T_r))
        stamps = (t_r if t_r is not None else t_e if t_e is not None else np.arange(len(T_r), dtype=float))
    else:
        i_r, i_e = associate(t_r, t_e, max_diff)
        if len(i_r) == 0:
            raise TrajectoryError(
                f"no matching timestamps between reference ({len(t_r)} poses, {t_r.min() if len(t_r) else 0:.3f}.."
                f"{t_r.max() if len(t_r) else 0:.3f}) and estimate ({len(t_e)} poses, "
                f"{t_e.min() if len(t_e) else 0:.3f}..{t_e.max() if len(t_e) else 0:.3f}) with max_diff {max_diff} s")
        stamps = t_r[i_r]
    A, B = T_r[i_r], T_e[i_e]
    ok = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    return np.asarray(stamps)[ok], A[ok], B[ok]


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """... x 4 x 4 poses with their rotation blocks replaced by the nearest rotations (SVD projection)."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[..., :3, :3])
    flip = np.linalg.det(U @ Vt) < 0
    U[flip, :, -1] *= -1
    T[..., :3, :3] = U @ Vt
    return T


def rotation_angle_deg(T: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) of ... x 4 x 4 poses, measured on their nearest rotations."""
    R = nearest_rigid(T)[..., :3, :3].reshape(-1, 3, 3)
    return np.degrees(Rotation.from_matrix(R).magnitude()).reshape(np.shape(T)[:-2])


# ---------------------------------------------------------------- alignment
def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R, t, s) with y ~ s R x + t (Umeyama 1991).

    Args:
        x, y: N x 3 corresponding points (estimate, reference).
    Raises:
        TrajectoryError: fewer than 3 points or a degenerate (e.g. collinear) configuration.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise TrajectoryError(f"umeyama: need two N x 3 arrays, got {x.shape} and {y.shape}")
    n = len(x)
    if n < 3:
        raise TrajectoryError(f"alignment needs at least 3 associated poses, got {n}")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x = np.sum(xc ** 2) / n
    cov = yc.T @ xc / n
    U, d, Vt = np.linalg.svd(cov)
    rank = np.count_nonzero(d > np.finfo(d.dtype).eps)
    # positions that differ only by rounding (a chained identity far from the origin) are stationary too
    stationary = np.sqrt(sigma_x) <= 1e-9 * (1.0 + float(np.linalg.norm(mx)))
    if rank == 0 or stationary:
        # A stationary estimate (e.g. the identity baseline) or reference: every rotation is
        # optimal for SE(3) (the residuals' norms do not depend on it), so take R = I and match
        # the centroids; the scale of Sim(3) is undefined.
        if with_scale:
            raise TrajectoryError("alignment impossible: the positions are degenerate (all equal)")
        return np.eye(3), my - mx, 1.0
    # Rank 1 (collinear motion) leaves a rotation about the line free; the SVD solution below
    # is still a least-squares optimum (evo refuses rank < 2; we keep it so straight-line
    # trajectories can be scored).
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(d) @ S) / sigma_x) if with_scale else 1.0
    t = my - s * R @ mx
    return R, t, s


def align_trajectory(T_ref: np.ndarray, T_est: np.ndarray, align: str = "se3") -> tuple[np.ndarray, np.ndarray, float]:
    """Aligned estimate poses (M x 4 x 4, translation scaled by s), T_align (4x4 [sR|t]) and s."""
    if align not in ALIGNMENTS:
        raise TrajectoryError(f"alignment must be one of {ALIGNMENTS}, got {align!r}")
    if align == "none":
        return T_est.copy(), np.eye(4), 1.0
    R, t, s = umeyama(T_est[:, :3, 3], T_ref[:, :3, 3], with_scale=align == "sim3")
    out = T_est.copy()
    out[:, :3, :3] = R @ T_est[:, :3, :3]
    out[:, :3, 3] = s * T_est[:, :3, 3] @ R.T + t
    T_align = np.eye(4)
    T_align[:3, :3] = s * R
    T_align[:3, 3] = t
    return out, T_align, s


# ------------------------------------------------------------------ metrics
def ate(ref: TrajectoryLike, est: TrajectoryLike, align: str = "se3", max_diff: float = 0.01) -> ATEResult:
    """Absolute trajectory error of `est` against `ref` (translation part, metres).

    Args:
        ref, est: TUM file paths, (timestamps, N x 4 x 4 poses) tuples, or pose arrays already in
            correspondence (same length; NaN rows skipped).
        align: "se3" (evo -a), "sim3" (evo -as) or "none".
        max_diff: maximum timestamp difference for association, seconds.
    Returns:
        ATEResult (`.stats.rmse`, `.stats.mean`, ... and the aligned positions for plotting).
    """
    stamps, A, B = associated_poses(ref, est, max_diff)
    if len(A) == 0:
        raise TrajectoryError("no pose pairs with finite values to evaluate")
    B_al, T_align, s = align_trajectory(A, B, align)
    err = np.linalg.norm(A[:, :3, 3] - B_al[:, :3, 3], axis=1)
    return ATEResult(stats=Stats.of(err), errors=err, timestamps=np.asarray(stamps), positions_ref=A[:, :3, 3],
                     positions_est_aligned=B_al[:, :3, 3], T_align=T_align, scale=s, align=align)


def ate_rmse(gt_poses: Optional[np.ndarray], T_world_cam: np.ndarray, align: str = "se3") -> Optional[float]:
    """ATE RMSE (metres, `align`-aligned) of poses in frame-by-frame correspondence with the ground truth
    `gt_poses` (N x 4 x 4; frames without a ground-truth pose are NaN and skipped); None without ground truth.

    Stationary estimates (the identity baseline) are scored too: `align_trajectory` aligns them by their centroid.
    """
    if gt_poses is None:
        return None
    return float(ate(np.asarray(gt_poses), np.asarray(T_world_cam), align=align).stats.rmse)


def rpe(ref: TrajectoryLike, est: TrajectoryLike, delta: int = 1, align: str = "none",
        max_diff: float = 0.01) -> RPEResult:
    """Relative pose error over `delta` associated frames (evo_rpe --delta D --delta_unit f).

    Rigid alignment does not change RPE; "sim3" rescales the estimate's translations first.
    Returns:
        RPEResult with translation errors (metres per delta) and rotation errors (degrees).
    """
    if delta < 1:
        raise TrajectoryError(f"RPE delta must be >= 1 frame, got {delta}")
    _, A, B = associated_poses(ref, est, max_diff)
    A, B = nearest_rigid(A), nearest_rigid(B)
    if align != "none":
        B, _, _ = align_trajectory(A, B, align)
    ids = np.arange(0, len(A), delta)
    pairs = np.stack([ids[:-1], ids[1:]], axis=1)
    if len(pairs) == 0:
        raise TrajectoryError(f"RPE with delta {delta} needs more than {delta} associated poses, got {len(A)}")
    i, j = pairs[:, 0], pairs[:, 1]
    Q = se3_inv(A[i]) @ A[j]
    P = se3_inv(B[i]) @ B[j]
    E = se3_inv(Q) @ P
    return RPEResult(trans=Stats.of(np.linalg.norm(E[:, :3, 3], axis=1)),
                     rot_deg=Stats.of(rotation_angle_deg(E)), delta=delta, pairs=pairs)


@dataclass
class MotionRatios:
    """How far an estimate turns and moves against the reference over `delta`-frame windows.

    Attributes:
        rotation: sum of the estimate's rotation angles / sum of the reference's (1 = turns as much).
        translation: the same for the translation lengths.
        rotation_axes: least-squares factor of the estimate's rotation vector on the reference's, per
            camera axis (x, y, z): a focal-length error scales x and y (pitch, yaw) but not z (roll).
        delta: window length in frames.
    """

    rotation: float
    translation: float
    rotation_axes: tuple[float, float, float]
    delta: int


def motion_ratios(ref: TrajectoryLike, est: TrajectoryLike, delta: int = 20, max_diff: float = 0.01) -> MotionRatios:
    """Relative motion size of `est` against `ref` over overlapping `delta`-frame windows: a
    systematic under- or over-estimate of turning or moving shows here when ATE only says "off"."""
    if delta < 1:
        raise TrajectoryError(f"motion ratios need delta >= 1 frame, got {delta}")
    _, A, B = associated_poses(ref, est, max_diff)
    if len(A) <= delta:
        raise TrajectoryError(f"motion ratios with delta {delta} need more than {delta} associated poses, got {len(A)}")
    A, B = nearest_rigid(A), nearest_rigid(B)  # reference poses are stored with few digits
    Q = se3_inv(A[:-delta]) @ A[delta:]
    P = se3_inv(B[:-delta]) @ B[delta:]

    def rotvec(T: np.ndarray) -> np.ndarray:
        return Rotation.from_matrix(nearest_rigid(T)[:, :3, :3]).as_rotvec()

    rq, rp = rotvec(Q), rotvec(P)
    axes = tuple(float((rp[:, k] * rq[:, k]).sum() / max((rq[:, k] ** 2).sum(), 1e-18)) for k in range(3))
    return MotionRatios(
        rotation=float(np.linalg.norm(rp, axis=1).sum() / max(np.linalg.norm(rq, axis=1).sum(), 1e-18)),
        translation=float(np.linalg.norm(P[:, :3, 3], axis=1).sum() / max(np.linalg.norm(Q[:, :3, 3], axis=1).sum(), 1e-18)),
        rotation_axes=axes, delta=delta)
