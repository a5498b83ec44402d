"""L_pose of the paper (eq. 1-2) with the sensor depth of the target, and its known improvements.

Per scale l (1, 1/2, 1/4, 1/8): images area-downsampled, the target depth
downsampled as the mean of its valid pixels, K scaled; the reference is warped
into the target view with the predicted T_ref_tgt, and

    L_vs^l  = sum_p E(p) M(p) err(p) / sum_p M(p)      (M: valid depth, in view[, auto-mask])
    L_reg^l = mean_p BCE(E(p), 1) = mean_p -log E(p)
    L_pose  = sum_l L_vs^l + lambda_e L_reg^l          (lambda_e = 0.2)

err is |I_t - warp(I_r)| averaged over RGB in [0, 1] ("l1", the paper) or
0.85 (1 - SSIM)/2 + 0.15 L1 ("ssim", Monodepth2). Normalising by the valid
pixel count (SfmLearner-Pytorch takes the mean over all pixels, which rewards
poses that push the view out of the image) is a choice of this implementation.
Auto-masking (Monodepth2) drops pixels whose unwarped error |I_t - I_r| is
already below the warped one (static camera, textureless or moving content).
`depth_weight` > 0 adds SC-SfMLearner's geometric consistency at every scale,
w * mean_p |z_r(p) - D_r(p')| / (z_r + D_r): the target's points moved by the
pose must land at the reference's own sensor depth (this needs the reference
depth too). Meant to pin the size of the motion, which photometry over smooth
texture constrains only weakly; in self-training on held-out synthetic scenes it
corrected some sizes and spoiled others (docs/sfm.md), so it is off by default.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import torch
import torch.nn.functional as F

from adapt.pose.config import PoseLossConfig
from adapt.pose.network import PoseExpNet
from adapt.pose.warp import depth_mismatch, inverse_warp, scale_K


@dataclass
class PoseLossOutput:
    """Result of `pose_loss`.

    Attributes:
        loss: scalar tensor L_pose (differentiable w.r.t. the network).
        pose_vec: [B x 6] predicted [t, r] of T_ref_tgt (with grad).
        T_ref_tgt: [B x 4 x 4] the same as matrices (detached).
        stats: floats for logging: "photo" (sum over scales of L_vs), "reg", "valid" (share of
            full-scale pixels used), "mask" (mean full-scale explainability).
    """

    loss: torch.Tensor
    pose_vec: torch.Tensor
    T_ref_tgt: torch.Tensor
    stats: dict = field(default_factory=dict)


# ---------------------------------------------------------------- pieces
def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3x3 windows with reflection padding (Monodepth2), [B x C x H x W] in [0, 1]."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    s_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    s_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    s_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    n = (2 * mu_x * mu_y + c1) * (2 * s_xy + c2)
    d = (mu_x ** 2 + mu_y ** 2 + c1) * (s_x + s_y + c2)
    return (n / d).clamp(-1, 1)


def photometric_error(a: torch.Tensor, b: torch.Tensor, kind: str = "l1") -> torch.Tensor:
    """[B x 1 x H x W] per-pixel error between two [B x 3 x H x W] images in [0, 1]."""
    l1 = (a - b).abs().mean(1, keepdim=True)
    if kind == "l1":
        return l1
    return 0.85 * ((1 - ssim(a, b)) / 2).mean(1, keepdim=True) + 0.15 * l1


def level_size(h: int, w: int, level: int) -> tuple[int, int]:
    """(height, width) of scale `level` of an H x W image: halved per level, rounded up like the network's."""
    return (h, w) if level == 0 else (-(-h // 2 ** level), -(-w // 2 ** level))


def downsample_depth(depth: torch.Tensor, size: tuple[int, int], min_valid: float = 0.5) -> torch.Tensor:
    """Area-downsample [B x 1 x H x W] depth, averaging valid (> 0) pixels only; 0 where too few are valid."""
    if tuple(depth.shape[-2:]) == tuple(size):
        return depth
    valid = (depth > 0).to(depth.dtype)
    s = F.interpolate(depth * valid, size=size, mode="area")
    n = F.interpolate(valid, size=size, mode="area")
    return torch.where(n >= min_valid, s / n.clamp_min(1e-6), torch.zeros_like(s))


def explainability_loss(masks: Sequence[torch.Tensor]) -> torch.Tensor:
    """Sum over scales of mean BCE(mask, 1)."""
    total = masks[0].new_zeros(())
    for m in masks:
        total = total + F.binary_cross_entropy(m, torch.ones_like(m))
    return total


def photometric_loss(
    target: torch.Tensor,
    ref: torch.Tensor,
    depth_t: torch.Tensor,
    K: torch.Tensor,
    T_ref_tgt: torch.Tensor,
    masks: Optional[Sequence[torch.Tensor]] = None,
    cfg: Optional[PoseLossConfig] = None,
) -> tuple[torch.Tensor, dict]:
    """Multi-scale view-synthesis loss sum_l L_vs^l (eq. 1), without the regulariser.

    Args:
        target, ref: [B x 3 x H x W] RGB in [0, 1].
        depth_t: [B x 1 x H x W] target sensor depth in metres (0 = invalid).
        K: [B x 3 x 3] (or [3 x 3]) intrinsics at H x W.
        T_ref_tgt: [B x 4 x 4] pose mapping target-camera points into the reference camera.
        masks: explainability masks [B x 1 x h_l x w_l], finest first (None: weight 1, sizes
            H/2^l rounded up like the network's).
        cfg: loss options (photometric kind, auto_mask, number of scales).
    Returns:
        (loss, stats) with stats "valid" (share of full-scale pixels used).
    """
    cfg = cfg or PoseLossConfig()
    b, _, h, w = target.shape
    if K.dim() == 2:
        K = K.expand(b, 3, 3)
    total = target.new_zeros(())
    stats = {}
    for level in range(cfg.scales):
        if masks is not None and cfg.use_exp:
            mask = masks[level]
            size = tuple(mask.shape[-2:])
        else:
            mask = None
            size = level_size(h, w, level)
        if size == (h, w):
            tgt_l, ref_l, d_l, K_l = target, ref, depth_t, K
        else:
            tgt_l = F.interpolate(target, size=size, mode="area")
            ref_l = F.interpolate(ref, size=size, mode="area")
            d_l = downsample_depth(depth_t, size, cfg.min_depth_valid)
            K_l = scale_K(K, size[1] / w, size[0] / h)
        warped, valid = inverse_warp(ref_l, d_l, T_ref_tgt, K_l)
        err = photometric_error(tgt_l, warped, cfg.photometric)
        if cfg.auto_mask:
            with torch.no_grad():
                err_id = photometric_error(tgt_l, ref_l, cfg.photometric)
                valid = valid * (err.detach() + 1e-5 < err_id).to(valid.dtype)  # ties (static) are dropped
        weighted = err * valid if mask is None else err * valid * mask
        total = total + weighted.sum() / valid.sum().clamp_min(1.0)
        if level == 0:
            stats["valid"] = float(valid.mean())
    return total, stats


# Depth differences above this (normalised, ~4 cm at 1 m) are occlusions or depth edges, not pose
# error: truncated there, so they neither pull nor push (with the plain mean, the occlusions a motion
# uncovers made shorter motions cheaper on the synthetic scenes).
DEPTH_ERR_CAP = 0.02


def depth_consistency_loss(
    depth_t: torch.Tensor,
    depth_r: torch.Tensor,
    K: torch.Tensor,
    T_ref_tgt: torch.Tensor,
    cfg: Optional[PoseLossConfig] = None,
) -> torch.Tensor:
    """Sum over scales of the mean normalised depth difference (`warp.depth_mismatch`) truncated at
    DEPTH_ERR_CAP, unweighted.

    depth_t, depth_r: [B x 1 x H x W] sensor depths of target and reference (0 = invalid);
    K: [B x 3 x 3] or [3 x 3] at H x W; scales as `photometric_loss` (cfg.scales, cfg.min_depth_valid).
    """
    cfg = cfg or PoseLossConfig()
    b, _, h, w = depth_t.shape
    if K.dim() == 2:
        K = K.expand(b, 3, 3)
    total = depth_t.new_zeros(())
    for level in range(cfg.scales):
        size = level_size(h, w, level)
        d_t = downsample_depth(depth_t, size, cfg.min_depth_valid)  # unchanged at full size
        d_r = downsample_depth(depth_r, size, cfg.min_depth_valid)
        K_l = K if size == (h, w) else scale_K(K, size[1] / w, size[0] / h)
        err, ok = depth_mismatch(d_t, d_r, T_ref_tgt, K_l)
        total = total + (err.clamp(max=DEPTH_ERR_CAP) * ok).sum() / ok.sum().clamp_min(1.0)
    return total


def pose_loss(
    net: PoseExpNet,
    target: torch.Tensor,
    ref: torch.Tensor,
    depth_t: torch.Tensor,
    K: torch.Tensor,
    cfg: Optional[PoseLossConfig] = None,
    depth_r: Optional[torch.Tensor] = None,
) -> PoseLossOutput:
    """L_pose (paper eq. 2) of a batch of (target, reference) pairs: runs `net` and the loss.

    Args:
        net: a PoseExpNet with n_refs = 1 (explainability decoder optional).
        target, ref: [B x 3 x H x W] RGB in [0, 1] (the network gets them scaled to [-1, 1]).
        depth_t: [B x 1 x H x W] (or [B x H x W]) target sensor depth, metres, 0 = invalid.
        K: [B x 3 x 3] or [3 x 3] intrinsics at H x W.
        cfg: PoseLossConfig (None: the paper's loss).
        depth_r: [B x 1 x H x W] reference sensor depth; needed when cfg.depth_weight > 0.
    Returns:
        PoseLossOutput with `.loss` (add lambda_pose * loss to a joint objective).
    """
    cfg = cfg or PoseLossConfig()
    if depth_t.dim() == 3:
        depth_t = depth_t[:, None]
    if cfg.depth_weight > 0 and depth_r is None:
        raise ValueError("pose_loss: depth_weight > 0 needs the reference depth (depth_r)")
    pose, masks = net(target * 2 - 1, ref * 2 - 1)
    vec = pose[:, 0]
    T = net.to_matrix(vec, depth_t)
    use_masks = masks if (cfg.use_exp and masks) else None
    photo, stats = photometric_loss(target, ref, depth_t, K, T, use_masks, cfg)
    reg = explainability_loss(masks[: cfg.scales]) if use_masks is not None else photo.new_zeros(())
    loss = photo + cfg.lambda_e * reg
    if cfg.depth_weight > 0:
        if depth_r.dim() == 3:
            depth_r = depth_r[:, None]
        geo = depth_consistency_loss(depth_t, depth_r, K, T, cfg)
        loss = loss + cfg.depth_weight * geo
        stats["depth"] = float(geo.detach())
    stats.update(photo=float(photo.detach()), reg=float(reg.detach()),
                 mask=float(masks[0].detach().mean()) if masks else 1.0)
    return PoseLossOutput(loss=loss, pose_vec=vec, T_ref_tgt=T.detach(), stats=stats)
