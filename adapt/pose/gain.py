"""Label-free calibration of the pose network's motion size by view synthesis.

A self-trained pose network's trajectories often have a better shape than size: on held-out
synthetic scenes they come out 3-8 % too long or too short (two seed-1 scenes: SE(3)-aligned ATE
1.18 / 2.25 cm, Sim(3)-aligned 0.21 / 1.22), which SE(3)-aligned ATE counts in full. The sensor
depth makes the size observable: one gain g for the whole sequence, scaling every predicted
6-vector, is chosen so that the trajectory chained from the scaled steps explains views a few
frames apart best (the L1 view-synthesis loss, over many pairs, at a finer resolution than the
network's input). One scalar pooled over a sequence does not run off as per-pair refinement
(adapt.pose.refine) can. Measured (docs/sfm.md, "Seventh session"): it fixes sizes that were far
off but pulls right ones down by up to ~11 % (most likely because the network's direction errors
make a smaller motion cheaper), so SfMPoseSource leaves it off by default.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from adapt.pose.losses import PoseLossConfig, photometric_loss
from adapt.pose.network import pose_vec_to_mat
from mvss_geo.geometry import relative_pose, se3_inv


@dataclass
class GainFit:
    """The chosen gain and the loss curve it came from (mean loss per pair at each gain tried, in order of gain)."""

    gain: float
    grid: np.ndarray
    loss: np.ndarray
    at_edge: bool = False  # the best coarse gain is an end of the searched range: the true one may lie beyond


def mean_pair_loss(T_ref_tgt: torch.Tensor, target: torch.Tensor, ref: torch.Tensor, depth_t: torch.Tensor,
                   K: torch.Tensor, cfg: PoseLossConfig, batch: int = 32) -> float:
    """Mean per-pair view-synthesis loss of [B x 4 x 4] poses over B (target, reference) pairs."""
    total = 0.0
    with torch.no_grad():
        for a in range(0, T_ref_tgt.shape[0], batch):
            sl = slice(a, a + batch)
            loss, _ = photometric_loss(target[sl], ref[sl], depth_t[sl], K[sl], T_ref_tgt[sl], None, cfg)
            total += float(loss) * target[sl].shape[0]
    return total / T_ref_tgt.shape[0]


def chain(T_ref_tgt: np.ndarray, keyframes: Sequence[int]) -> np.ndarray:
    """Poses of frames 0..n-1 in frame 0's camera from the steps T_j_k (target keyframe k = keyframes[j - 1],
    reference j, for j = 1..n-1), chained as `SfMPoseSource.track` chains them."""
    n = len(keyframes) + 1
    poses = np.zeros((n, 4, 4))
    poses[0] = np.eye(4)
    for j in range(1, n):
        poses[j] = poses[keyframes[j - 1]] @ se3_inv(T_ref_tgt[j - 1])
    return poses


def fit_motion_gain(loss_at: Callable[[float], float], low: float = 0.5, high: float = 2.0, coarse: int = 13,
                    fine: int = 9) -> GainFit:
    """The gain g in [low, high] minimising `loss_at(g)`.

    A coarse grid of `coarse` gains, evenly spaced in log g, finds the basin; a fine grid of `fine`
    gains spans the coarse step on either side of its best point, and a quadratic through the five
    fine points around the best one (least squares) places the minimum, kept within a fine step of it.
    """
    coarse_grid = np.geomspace(low, high, coarse)
    coarse_loss = np.array([loss_at(float(g)) for g in coarse_grid])
    i = int(np.argmin(coarse_loss))
    ratio = coarse_grid[1] / coarse_grid[0]
    fine_grid = np.geomspace(coarse_grid[i] / ratio, coarse_grid[i] * ratio, fine)
    fine_loss = np.array([loss_at(float(g)) for g in fine_grid])
    j = int(np.argmin(fine_loss))
    gain = float(fine_grid[j])
    lo, hi = max(0, j - 2), min(fine, j + 3)
    a, b, _ = np.polyfit(fine_grid[lo:hi], fine_loss[lo:hi], 2)
    if a > 0:
        gain = float(np.clip(-b / (2 * a), fine_grid[max(0, j - 1)], fine_grid[min(fine - 1, j + 1)]))
    grid = np.concatenate([coarse_grid, fine_grid])
    loss = np.concatenate([coarse_loss, fine_loss])
    order = np.argsort(grid, kind="stable")
    return GainFit(gain=gain, grid=grid[order], loss=loss[order], at_edge=i in (0, coarse - 1))


def span_loss_of_gain(vec: torch.Tensor, pivot: torch.Tensor | None, rotation: str, keyframes: Sequence[int],
                      spans: Sequence[tuple[int, int]], target: torch.Tensor, ref: torch.Tensor, depth_t: torch.Tensor,
                      K: torch.Tensor, cfg: PoseLossConfig) -> Callable[[float], float]:
    """loss_at(g) for `fit_motion_gain`: the step vectors `vec` (T_j_k of `chain`'s steps, with their pivots)
    scaled by g and chained into a trajectory, whose relative poses between the frames of each
    (a, b) in `spans` (target a, reference b; images given in that order) are scored by view synthesis.
    Scoring chained poses over several frames calibrates what the trajectory accumulates, and a
    longer span makes a wrong size cost more than a one-frame step does."""
    def loss_at(g: float) -> float:
        with torch.no_grad():
            steps = pose_vec_to_mat(vec * g, rotation, pivot).double().numpy()
        poses = chain(steps, keyframes)
        T = relative_pose(poses[[a for a, _ in spans]], poses[[b for _, b in spans]])  # T_b_a per span
        return mean_pair_loss(torch.tensor(T, dtype=torch.float32), target, ref, depth_t, K, cfg)
    return loss_at
