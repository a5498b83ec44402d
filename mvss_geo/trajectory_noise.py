"""Trajectories with a controlled error: ground truth plus drift and noise scaled to a chosen ATE.

The pose-error sweep of `mvss compare` adapts with such trajectories to show how segmentation F
falls with ATE. The error is a random walk of small SE(3) steps (drift: what odometry accumulates)
plus independent per-frame SE(3) jitter (noise), both applied in the camera frame, with rotation
and translation magnitudes tied by `rad_per_m` (0.5 rad per metre: 1 cm goes with ~0.29 degrees).
One random draw fixes the shape for a seed; a scalar factor then sets its size so that the
SE(3)-aligned ATE RMSE (mvss_geo.metrics.ate) equals the target.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mvss_geo.errors import ConfigError
from mvss_geo.metrics import ate


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """N x 6 (rotation vector, translation) -> N x 4 x 4 (first-order: R = exp(w), t = v)."""
    T = np.tile(np.eye(4), (len(xi), 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(xi[:, :3]).as_matrix()
    T[:, :3, 3] = xi[:, 3:]
    return T


def _perturbed(T_world_cam: np.ndarray, drift: np.ndarray, jitter: np.ndarray, scale: float) -> np.ndarray:
    n = len(T_world_cam)
    steps = _exp_se3(scale * drift)
    walk = np.empty((n, 4, 4))
    walk[0] = np.eye(4)
    for i in range(1, n):                     # n small matrix products: the trajectory, not pixels
        walk[i] = walk[i - 1] @ steps[i]
    return T_world_cam @ walk @ _exp_se3(scale * jitter)


def perturb_trajectory(T_world_cam: np.ndarray, ate_m: float, seed: int = 0, drift_share: float = 0.7,
                       rad_per_m: float = 0.5) -> np.ndarray:
    """N x 4 x 4 camera-to-world poses whose SE(3)-aligned ATE RMSE against `T_world_cam` is `ate_m`
    (to 1 %): drift (random walk, `drift_share` of the unscaled step size) plus per-frame jitter."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) < 3 or not np.isfinite(T).all():
        raise ConfigError("perturb_trajectory: needs at least 3 finite 4x4 poses")
    if ate_m < 0:
        raise ConfigError(f"perturb_trajectory: ate_m must be >= 0, got {ate_m}")
    if ate_m == 0:
        return T.copy()
    rng = np.random.default_rng(seed)
    unit = np.array([rad_per_m] * 3 + [1.0] * 3)
    drift = rng.normal(size=(len(T), 6)) * unit * drift_share
    jitter = rng.normal(size=(len(T), 6)) * unit * (1 - drift_share)
    idx = np.arange(len(T), dtype=np.float64)

    def error(scale: float) -> float:
        return float(ate((idx, T), (idx, _perturbed(T, drift, jitter, scale)), align="se3").stats.rmse)

    scale = 1e-3
    for _ in range(8):                          # ATE is close to linear in the scale: a few secant steps
        e = error(scale)
        if e <= 0:
            scale *= 10
            continue
        if abs(e - ate_m) <= 0.01 * ate_m:
            break
        scale *= ate_m / e
    return _perturbed(T, drift, jitter, scale)
