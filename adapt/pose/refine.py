"""Test-time photometric refinement of predicted poses (a known SfMLearner follow-up, REFERENCE section 5).

Starting from the network's pose vectors, the same view-synthesis loss (sensor
depth of the target, no explainability mask) is minimised over the 6 pose
parameters of each pair by Adam. The network is not changed. Off by default:
`SfMPoseSource(refine_steps=0)` reports the network alone.
"""
from __future__ import annotations

import torch

from adapt.pose.losses import PoseLossConfig, photometric_loss
from adapt.pose.network import pose_vec_to_mat


def refine_pose_vectors(
    vec: torch.Tensor,
    target: torch.Tensor,
    ref: torch.Tensor,
    depth_t: torch.Tensor,
    K: torch.Tensor,
    steps: int = 30,
    lr: float = 2e-3,
    rotation: str = "euler",
    cfg: PoseLossConfig | None = None,
    pivot: torch.Tensor | None = None,
) -> torch.Tensor:
    """Minimise the photometric loss over [B x 6] pose vectors (T_ref_tgt) from `vec`; returns the refined vectors.

    pivot: [B x 3] pivots when the vectors use the pivot parameterisation (PoseExpNet(pivot="depth")).
    Pairs are independent (Adam is per parameter and each pair's loss depends only on its own vector).
    """
    cfg = cfg or PoseLossConfig(use_exp=False)
    x = vec.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    b = x.shape[0]
    for _ in range(steps):
        loss, _ = photometric_loss(target, ref, depth_t, K, pose_vec_to_mat(x, rotation, pivot), None, cfg)
        opt.zero_grad(set_to_none=True)
        (loss * b).backward()  # per-pair scale: each pair's mean error, not the batch mean
        opt.step()
        sched.step()
    return x.detach()
