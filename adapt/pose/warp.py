"""Differentiable inverse warp through sensor depth (paper eq. 3 read backwards).

For every target pixel p_t with sensor depth d_t: X_t = d_t K^-1 p_t,
X_r = T_ref_tgt X_t, p_r = K X_r / Z_r; the reference image is sampled at p_r
(bilinear, border padding), giving the reference as seen from the target view.
`depth_mismatch` compares the same points with the reference's own sensor depth.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

_GRIDS: dict[tuple, torch.Tensor] = {}


def pixel_grid(h: int, w: int, dtype: torch.dtype = torch.float32, device="cpu") -> torch.Tensor:
    """[3 x H*W] homogeneous pixel coordinates (u = column, v = row, 1); cached per size."""
    key = (h, w, dtype, str(device))
    if key not in _GRIDS:
        v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                              torch.arange(w, dtype=dtype, device=device), indexing="ij")
        _GRIDS[key] = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=dtype, device=device)])
    return _GRIDS[key]


def scale_K(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """[B x 3 x 3] intrinsics after resizing by (sx, sy), pixel-centre convention c' = (c + 0.5) s - 0.5
    (the same as mvss_geo.geometry.scale_intrinsics)."""
    Ks = K.clone()
    Ks[:, 0, 0] = K[:, 0, 0] * sx
    Ks[:, 1, 1] = K[:, 1, 1] * sy
    Ks[:, 0, 2] = (K[:, 0, 2] + 0.5) * sx - 0.5
    Ks[:, 1, 2] = (K[:, 1, 2] + 0.5) * sy - 0.5
    return Ks


def project_to_ref(
    depth_t: torch.Tensor, T_ref_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each target pixel lands in the reference view.

    Args:
        depth_t: [B x 1 x H x W] target sensor depth in metres (0 = invalid).
        T_ref_tgt: [B x 4 x 4] maps target-camera points into the reference camera.
        K: [B x 3 x 3] intrinsics of both images at this resolution.
    Returns:
        grid: [B x H x W x 2] sampling grid for `F.grid_sample(..., align_corners=True)` (0 where invalid).
        z_ref: [B x 1 x H x W] depth of the target's points in the reference camera.
        valid: [B x 1 x H x W] bool, the target depth is valid and the point lands in front of the
            reference camera and inside its image (within half a pixel of the outer pixel centres).
    """
    b, _, h, w = depth_t.shape
    pix = pixel_grid(h, w, depth_t.dtype, depth_t.device)  # 3 x HW
    d = depth_t.reshape(b, 1, h * w)
    X_t = (torch.linalg.inv(K) @ pix) * d  # B x 3 x HW
    R, t = T_ref_tgt[:, :3, :3], T_ref_tgt[:, :3, 3:]
    p = K @ (R @ X_t + t)
    z = p[:, 2:3]
    zs = torch.where(z > 1e-6, z, torch.ones_like(z))  # avoid division by ~0 (those pixels are invalid)
    u, v = p[:, 0:1] / zs, p[:, 1:2] / zs
    valid = (d > 0) & (z > 1e-6) & (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
    grid = torch.cat([2 * u / max(w - 1, 1) - 1, 2 * v / max(h - 1, 1) - 1], dim=1)  # B x 2 x HW
    grid = grid.permute(0, 2, 1).reshape(b, h, w, 2)
    grid = torch.where(valid.reshape(b, h, w, 1), grid, torch.zeros_like(grid))  # keep invalid samples finite
    return grid, z.reshape(b, 1, h, w), valid.reshape(b, 1, h, w)


def inverse_warp(
    ref: torch.Tensor, depth_t: torch.Tensor, T_ref_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp the reference image into the target view.

    Args:
        ref: [B x C x H x W] reference image.
        depth_t: [B x 1 x H x W] target sensor depth in metres (0 = invalid).
        T_ref_tgt: [B x 4 x 4] maps target-camera points into the reference camera.
        K: [B x 3 x 3] intrinsics of both images at this resolution.
    Returns:
        warped: [B x C x H x W] reference resampled at the target pixels.
        valid: [B x 1 x H x W] float, `project_to_ref`'s validity (border padding covers the half-pixel rim).
    """
    grid, _, valid = project_to_ref(depth_t, T_ref_tgt, K)
    warped = F.grid_sample(ref, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return warped, valid.to(ref.dtype)


def depth_mismatch(
    depth_t: torch.Tensor, depth_r: torch.Tensor, T_ref_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Geometric consistency of a pose with both sensor depths (SC-SfMLearner's normalised difference).

    Each target point moved into the reference camera has a depth z; the reference's sensor
    depth D at the pixel it lands on should agree: err = |z - D| / (z + D), in [0, 1).
    Reference depth is sampled bilinearly where all four neighbours are valid.
    Returns (err, valid) as [B x 1 x H x W] (valid float).
    """
    grid, z, valid = project_to_ref(depth_t, T_ref_tgt, K)
    has = (depth_r > 0).to(depth_r.dtype)
    d_sum = F.grid_sample(depth_r * has, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    n = F.grid_sample(has, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    ok = valid & (n > 0.999)
    d = d_sum / n.clamp_min(1e-6)
    err = (z - d).abs() / (z + d).clamp_min(1e-6)
    return torch.where(ok, err, torch.zeros_like(err)), ok.to(depth_t.dtype)
