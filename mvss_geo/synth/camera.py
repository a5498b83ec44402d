"""Kinect-like intrinsics and camera paths around the table (camera-to-world poses, OpenCV axes)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mvss_geo.geometry import scale_intrinsics
from mvss_geo.synth.config import SynthConfig

BASE_WIDTH, BASE_HEIGHT = 640, 480


def intrinsics(config: SynthConfig, width: int = BASE_WIDTH, height: int = BASE_HEIGHT) -> np.ndarray:
    """3x3 K of the config (given at 640x480), scaled to width x height."""
    K = np.array([[config.fx, 0.0, config.cx], [0.0, config.fy, config.cy], [0.0, 0.0, 1.0]])
    if (width, height) == (BASE_WIDTH, BASE_HEIGHT):
        return K
    return scale_intrinsics(K, width / BASE_WIDTH, height / BASE_HEIGHT)


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """T_world_cam of a camera at `eye` looking at `target` (x right, y down, z forward), world z up."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    if roll:
        R = R @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = eye
    return T


def _spherical(radius: float, az: float, el: float) -> np.ndarray:
    return radius * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, dims: int) -> np.ndarray:
    """len(s) x dims smooth random curves in [-1, 1] (three sinusoids per dimension)."""
    f = rng.uniform(0.5, 3.0, size=(3, dims))
    ph = rng.uniform(0, 2 * np.pi, size=(3, dims))
    return np.sin(2 * np.pi * s[:, None, None] * f + ph).sum(axis=1) / 3.0


def arc_trajectory(config: SynthConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """n x 4 x 4 poses on a smooth arc above the table (GraspNet-like), with smooth jitter."""
    s = np.linspace(0.0, 1.0, n)
    az0 = rng.uniform(0, 2 * np.pi)
    span = np.radians(rng.uniform(*config.arc_deg)) * rng.choice([-1.0, 1.0])
    el = np.radians(rng.uniform(*config.elevation_deg, size=2))
    r = rng.uniform(*config.radius_m, size=2)
    target = np.array([*rng.uniform(-0.03, 0.03, 2), 0.03])
    jit_p = config.jitter_m * _smooth_noise(rng, s, 3)
    jit_a = np.radians(config.jitter_deg) * _smooth_noise(rng, s, 3)
    poses = np.empty((n, 4, 4))
    for i, si in enumerate(s):
        eye = target + _spherical(r[0] + (r[1] - r[0]) * si, az0 + span * si, el[0] + (el[1] - el[0]) * si)
        T = look_at(eye + jit_p[i], target)
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(jit_a[i]).as_matrix()
        poses[i] = T
    return poses


def random_views(config: SynthConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """n x 4 x 4 independent random views of the table (TOD-like)."""
    poses = np.empty((n, 4, 4))
    for i in range(n):
        eye = _spherical(rng.uniform(*config.radius_m), rng.uniform(0, 2 * np.pi),
                         np.radians(rng.uniform(*config.elevation_deg)))
        target = np.array([*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.0, 0.05)])
        poses[i] = look_at(target + eye, target, roll=np.radians(rng.uniform(-8, 8)))
    return poses


def camera_path(config: SynthConfig, seed: int, n: int) -> np.ndarray:
    """The scene's n camera-to-world poses, drawn from `seed` (trajectory kind from the config)."""
    rng = np.random.default_rng([int(seed), 2])
    return arc_trajectory(config, rng, n) if config.trajectory == "arc" else random_views(config, rng, n)
