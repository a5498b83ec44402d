"""Depth-only tracking flags views whose geometry cannot pin down the motion (a dominant plane)."""
import numpy as np
import pytest

from mvss_geo.frame import InMemorySequence, RGBDFrame
from odometry.prep import prepare
from odometry.registry import create

K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])


def _depth(planes: list[tuple[np.ndarray, float]], T_world_cam: np.ndarray, h: int = 120, w: int = 160) -> np.ndarray:
    """Ray-cast depth of the nearest of the world planes n . x = d seen from T_world_cam."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    depth = np.full((h, w), np.inf)
    for n, d in planes:
        denom = rays @ (R.T @ n)
        z = (d - n @ t) / np.where(np.abs(denom) > 1e-9, denom, np.nan)
        depth = np.where((z > 0.1) & (z < depth), z, depth)
    return np.where(np.isfinite(depth), depth, 0).astype(np.float32)


def _textured(h: int = 120, w: int = 160) -> np.ndarray:
    rng = np.random.default_rng(0)
    return (rng.random((h, w, 3)) * 255).astype(np.uint8)


PLANE = [(np.array([0.0, 0.0, 1.0]), 1.0)]                                  # a wall 1 m ahead
CORNER = [(np.array([0.0, 0.0, 1.0]), 1.2), (np.array([1.0, 0.0, 0.0]), 0.3),
          (np.array([0.0, 1.0, 0.0]), 0.25)]                                 # two walls and a floor


def _sequence(planes, n: int = 6) -> InMemorySequence:
    frames = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.004 * i, 0.0, 0.01 * i]                                # towards the wall, a little sideways
        frames.append(RGBDFrame(rgb=_textured(), depth_m=_depth(planes, T), K=K, timestamp=i / 30.0,
                                T_world_cam=T, name=f"f{i}"))
    return InMemorySequence(frames=frames, name="planes")


@pytest.mark.parametrize("scene, low", [(PLANE, True), (CORNER, False)])
def test_conditioning_is_near_zero_only_for_a_single_plane(scene, low):
    f = _sequence(scene, 1)[0]
    c = prepare(f).conditioning(0.02)
    assert (c < 1e-3) if low else (c > 0.05)


@pytest.mark.parametrize("backend", ["icp", "kiss"])
def test_depth_only_tracking_flags_a_view_of_one_plane_and_not_a_corner(backend):
    flat = create(backend, voxel_size=0.02) if backend == "kiss" else create(backend)
    traj = flat.track(_sequence(PLANE))
    reasons = dict(traj.unreliable)
    assert set(range(1, 6)) <= set(reasons) and all("3-D structure" in reasons[i] for i in range(1, 6))
    corner = (create(backend, voxel_size=0.02) if backend == "kiss" else create(backend)).track(_sequence(CORNER))
    assert not any("3-D structure" in why for _, why in corner.unreliable)


def test_the_check_can_be_turned_off():
    traj = create("icp", criteria={"min_conditioning": 0}).track(_sequence(PLANE))
    assert not any("3-D structure" in why for _, why in traj.unreliable)
