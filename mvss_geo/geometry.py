"""Camera geometry: SE(3) helpers, back-projection and the depth-based reprojection of paper eq. 3.

Conventions: poses are 4x4 homogeneous matrices named `T_to_from`
(`T_world_cam` maps camera coordinates into the world). Pixel (u, v) is
(column, row); the camera looks down +z (OpenCV convention).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.spatial.transform import Rotation


# --------------------------------------------------------------------- SE(3)
def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def se3_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of one (4x4) or many (N x 4 x 4) rigid transforms, without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3:] = -Rt @ t
    Ti[..., 3, 3] = 1.0
    return Ti


def scale_motion(T: np.ndarray, f: float) -> np.ndarray:
    """The rigid motion T scaled by f: rotation vector and translation times f (f = 1 / gap: one frame's
    share of a multi-frame step; f = dt ratio: a constant velocity over another interval)."""
    T = np.asarray(T, dtype=np.float64)
    return se3(Rotation.from_rotvec(Rotation.from_matrix(T[:3, :3]).as_rotvec() * f).as_matrix(), T[:3, 3] * f)


def relative_pose(T_world_a: np.ndarray, T_world_b: np.ndarray) -> np.ndarray:
    """T_b_a: maps points of camera a into camera b."""
    return se3_inv(T_world_b) @ T_world_a


def rotation_angle(T_or_R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians of a rotation or pose (batched)."""
    R = np.asarray(T_or_R)[..., :3, :3]
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation metres, rotation radians) of inv(T_a) @ T_b."""
    D = se3_inv(T_a) @ T_b
    return float(np.linalg.norm(D[:3, 3])), float(rotation_angle(D))


def pose_to_tum(T: np.ndarray) -> np.ndarray:
    """N x 4 x 4 poses -> N x 7 [tx ty tz qx qy qz qw] (TUM order, qw last)."""
    T = np.asarray(T).reshape(-1, 4, 4)
    quat_xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    return np.concatenate([T[:, :3, 3], quat_xyzw], axis=1)


def tum_to_pose(rows: np.ndarray) -> np.ndarray:
    """N x 7 [tx ty tz qx qy qz qw] -> N x 4 x 4 poses (quaternions are normalised)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 3:7]).as_matrix()
    T[:, :3, 3] = rows[:, :3]
    return T


# ------------------------------------------------------------ projection
def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) float32 H x W pixel coordinate grids."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    return u, v


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """H x W depth -> H x W x 3 XYZ image in the camera frame (x=(u-cx)z/fx, y=(v-cy)z/fy, z).

    Invalid depth (0) gives the point (0, 0, 0).
    """
    h, w = depth_m.shape
    u, v = pixel_grid(h, w)
    z = depth_m.astype(np.float32)
    x = (u - np.float32(K[0, 2])) * z / np.float32(K[0, 0])
    y = (v - np.float32(K[1, 2])) * z / np.float32(K[1, 1])
    return np.stack([x, y, z], axis=-1)


def depth_to_points(depth_m: np.ndarray, K: np.ndarray, stride: int = 1) -> np.ndarray:
    """Valid-depth pixels -> M x 3 float32 point cloud in the camera frame (every `stride`-th pixel)."""
    xyz = backproject(depth_m[::stride, ::stride], _scale_K(K, stride))
    return xyz[xyz[..., 2] > 0]


def _scale_K(K: np.ndarray, stride: int) -> np.ndarray:
    """K of an image subsampled by taking every `stride`-th pixel (pixel centres at multiples of stride)."""
    if stride == 1:
        return K
    Ks = np.array(K, dtype=np.float64)
    Ks[:2] /= stride
    return Ks


def project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """... x 3 camera-frame points -> (u, v, z). Points with z <= 0 get u = v = NaN."""
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = np.where(z > 0, z, np.nan)
        u = K[0, 0] * points[..., 0] / zs + K[0, 2]
        v = K[1, 1] * points[..., 1] / zs + K[1, 2]
    return u, v, z


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K after resizing an image by factors (sx, sy) (pixel-centre convention: c' = (c + 0.5) s - 0.5)."""
    Ks = np.array(K, dtype=np.float64)
    Ks[0, 0] *= sx
    Ks[1, 1] *= sy
    Ks[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return Ks


def crop_intrinsics(K: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """K after cropping an image so that pixel (x0, y0) becomes (0, 0)."""
    Kc = np.array(K, dtype=np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    return Kc


# ---------------------------------------------------------- reprojection
@dataclass
class Reprojection:
    """Where each pixel of a source view r lands in a target view t (paper eq. 3).

    Attributes (all H_r x W_r):
        u, v: float target pixel coordinates (NaN where the point is behind the camera).
        z: depth of the point in the target camera frame.
        valid: source depth valid, lands inside the target image, and passes the
            visibility test against the target depth (when one was given).
        ui, vi: int32 rounded target pixel (only meaningful where `valid`).
    """

    u: np.ndarray
    v: np.ndarray
    z: np.ndarray
    valid: np.ndarray
    ui: np.ndarray
    vi: np.ndarray


def reproject(
    depth_r: np.ndarray,
    K_r: np.ndarray,
    T_t_r: np.ndarray,
    K_t: np.ndarray,
    target_shape: tuple[int, int],
    depth_t: Optional[np.ndarray] = None,
    abs_tol_m: float = 0.02,
    rel_tol: float = 0.03,
) -> Reprojection:
    """Map every valid-depth pixel of view r into view t and test its visibility.

    A pixel is kept when its depth is valid, it projects in front of camera t and
    inside the target image, and it is not occluded: its predicted depth must not
    lie behind the nearest surface that lands on the same target pixel
    (a z-buffer over the source points) and, when `depth_t` is given, it must
    agree with the measured target depth within `abs_tol_m + rel_tol * z`.
    Target pixels with invalid depth count as not verifiable (not valid).
    """
    h_t, w_t = target_shape
    h, w = depth_r.shape
    f32 = np.float32
    z_r = np.asarray(depth_r, dtype=f32)
    # The ray (x/z, y/z, 1) of a source pixel is separable in u and v, so the rotated ray is a
    # broadcast sum and each target coordinate costs one multiply-add per pixel (about 2x faster
    # than back-projecting to an XYZ image and multiplying by R).
    a = ((np.arange(w, dtype=f32) - f32(K_r[0, 2])) / f32(K_r[0, 0]))[None, :]
    b = ((np.arange(h, dtype=f32) - f32(K_r[1, 2])) / f32(K_r[1, 1]))[:, None]
    R = np.asarray(T_t_r[:3, :3], dtype=f32)
    t = np.asarray(T_t_r[:3, 3], dtype=f32)
    X = (R[0, 0] * a + R[0, 1] * b + R[0, 2]) * z_r + t[0]
    Y = (R[1, 0] * a + R[1, 1] * b + R[1, 2]) * z_r + t[1]
    z = (R[2, 0] * a + R[2, 1] * b + R[2, 2]) * z_r + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.where(z > 0, f32(1.0) / z, f32(np.nan))
        u = np.float64(K_t[0, 0]) * (X * inv_z) + np.float64(K_t[0, 2])
        v = np.float64(K_t[1, 1]) * (Y * inv_z) + np.float64(K_t[1, 2])
        ui = np.floor(u + 0.5)
        vi = np.floor(v + 0.5)
        valid = (z_r > 0) & (z > 1e-6) & (ui >= 0) & (ui < w_t) & (vi >= 0) & (vi < h_t)
    ui = np.where(valid, ui, 0).astype(np.int32)
    vi = np.where(valid, vi, 0).astype(np.int32)
    tol = abs_tol_m + rel_tol * z
    # Z-buffer among the source points themselves: the nearest one per target pixel wins.
    # Only the in-view points take part (compressed arrays).
    idx = np.flatnonzero(valid)
    flat = vi.ravel()[idx] * w_t + ui.ravel()[idx]
    z_v = z.ravel()[idx]
    tol_v = tol.ravel()[idx]
    zbuf = np.full(h_t * w_t, np.inf, dtype=f32)
    np.minimum.at(zbuf, flat, z_v)
    keep = z_v <= zbuf[flat] + tol_v
    if depth_t is not None:
        d_t = np.asarray(depth_t, dtype=f32).ravel()[flat]
        keep &= (d_t > 0) & (np.abs(z_v - d_t) <= tol_v)
    valid = np.zeros(h * w, dtype=bool)
    valid[idx[keep]] = True
    return Reprojection(u=u, v=v, z=z, valid=valid.reshape(h, w), ui=ui, vi=vi)


def warp_labels(labels_r: np.ndarray, rep: Reprojection, target_shape: tuple[int, int], fill: int = -1) -> np.ndarray:
    """Splat source labels into the target view along a Reprojection; unreached pixels get `fill`.

    Where several source pixels land on one target pixel the nearest wins.
    """
    h_t, w_t = target_shape
    out = np.full(h_t * w_t, fill, dtype=np.int32)
    idx = np.flatnonzero(rep.valid)
    if idx.size:
        order = idx[np.argsort(-rep.z.ravel()[idx], kind="stable")]  # far first, near overwrites
        flat = rep.vi.ravel()[order] * w_t + rep.ui.ravel()[order]
        out[flat] = labels_r.ravel()[order]
    return out.reshape(h_t, w_t)
