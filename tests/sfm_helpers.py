"""Tiny synthetic RGB-D views of a textured plane for the sfm tests (analytic rendering, no files), and a
pose network with a fixed output."""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from adapt.pose.network import PoseExpNet
from mvss_geo.frame import InMemorySequence, RGBDFrame
from mvss_geo.geometry import se3

K_TINY = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])


def texture(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Smooth colour texture of world plane coordinates -> ... x 3 uint8."""
    r = 0.5 + 0.5 * np.sin(7.0 * X) * np.cos(5.0 * Y)
    g = 0.5 + 0.5 * np.sin(4.0 * X + 3.0 * Y + 1.0)
    b = 0.5 + 0.5 * np.cos(9.0 * Y - 2.0 * X)
    return (np.stack([r, g, b], -1) * 255).round().astype(np.uint8)


def render_plane(T_world_cam: np.ndarray, K: np.ndarray = K_TINY, h: int = 48, w: int = 64,
                 name: str = "", plane_z: float = 2.0) -> RGBDFrame:
    """View of the world plane Z = plane_z (textured by `texture`) from camera T_world_cam."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rays_w = rays_c @ R.T
    s = (plane_z - c[2]) / rays_w[..., 2]  # ray parameter = camera-frame depth, since rays_c has z = 1
    P = c + s[..., None] * rays_w
    depth = np.where(s > 0, s, 0).astype(np.float32)
    return RGBDFrame(rgb=texture(P[..., 0], P[..., 1]), depth_m=depth, K=K, T_world_cam=T_world_cam, name=name)


def camera_path(n: int, step_m: float = 0.01, step_rad: float = 0.01, seed: int = 0) -> list[np.ndarray]:
    """A smooth camera trajectory over the plane (camera at z = 0 looking at +z)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=3); v = v / np.linalg.norm(v) * step_m
    wv = rng.normal(size=3); wv = wv / np.linalg.norm(wv) * step_rad
    return [se3(Rotation.from_rotvec(wv * i).as_matrix(), v * i) for i in range(n)]


def plane_sequence(n: int = 8, **kw) -> InMemorySequence:
    frames = [render_plane(T, name=f"{i:06d}") for i, T in enumerate(camera_path(n, **kw))]
    for i, f in enumerate(frames):
        f.timestamp = i / 30.0
    return InMemorySequence(frames=frames, name="plane")


class ConstantPoseNet(PoseExpNet):
    """Returns the same pose vector whatever the order of the images: inconsistent unless zero."""

    def __init__(self, vec):
        super().__init__(output_exp=False)
        self.vec = torch.tensor(vec, dtype=torch.float32)

    def forward(self, target, refs):
        return self.vec.expand(target.shape[0], 1, 6).clone(), []
