"""The per-frame pyramid engine of `rgbd` (odometry.pyramid): depth halving, intrinsics of
upsampled targets, and the sub-pixel target lookup on an exactly rendered pair."""
from __future__ import annotations

import numpy as np
import pytest

from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import pose_difference
from mvss_geo.geometry import scale_intrinsics
from odometry.pyramid import pyr_down_depth
from odometry.registry import create


def test_pyr_down_depth_plane_holes_and_edges():
    d = np.full((16, 20), 1.5, np.float32)
    out = pyr_down_depth(d, 0.14)
    assert out.shape == (8, 10) and np.allclose(out, 1.5)
    d[4:6, 6:8] = np.nan  # an invalid block stays invalid; a partly valid one keeps its valid mean
    d[8, 8] = np.nan
    out = pyr_down_depth(d, 0.14)
    assert np.isnan(out[2, 3]) and np.isfinite(out[4, 4]) and np.allclose(out[np.isfinite(out)], 1.5)
    step = np.full((16, 20), 1.0, np.float32)
    step[:, 10:] = 2.0  # a depth edge: no foreground/background mixtures
    out = pyr_down_depth(step, 0.14)
    assert set(np.unique(np.round(out, 6))) == {1.0, 2.0}


def test_upsampled_K_moves_with_the_pixels():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    p = np.array([0.1, -0.05, 1.2])
    u = K @ p / p[2]
    for s in (2, 4):
        u2 = scale_intrinsics(K, s, s) @ p / p[2]
        assert np.allclose(u2[:2], s * (u[:2] + 0.5) - 0.5)


def _render(T_world_cam: np.ndarray, K: np.ndarray, h: int, w: int) -> RGBDFrame:
    """Exact RGB-D image of a slanted, smoothly textured plane z = 1 + 0.3 x (world frame)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dw = rays @ R.T  # ray directions in the world
    n, c = np.array([-0.3, 0.0, 1.0]), 1.0  # plane n . X = c
    lam = (c - n @ t) / (dw @ n)
    X = t + lam[..., None] * dw
    depth = lam.astype(np.float32)  # camera z of the hit point (the rays have z = 1)
    x, y = X[..., 0], X[..., 1]
    tex = (0.5 + 0.18 * np.sin(41 * x + 3 * y) + 0.14 * np.sin(29 * y - 7 * x) + 0.1 * np.sin(67 * (x + y)))
    rgb = (np.clip(tex, 0, 1)[..., None] * np.array([255, 230, 200])).astype(np.uint8)
    return RGBDFrame(rgb=rgb, depth_m=depth, K=K, timestamp=0.0, T_world_cam=T_world_cam, name="plane")


@pytest.fixture(scope="module")
def plane_pair():
    from scipy.spatial.transform import Rotation

    h, w = 120, 160
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    Ta = np.eye(4)
    Tb = np.eye(4)
    Tb[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.4, 0.2], degrees=True).as_matrix()
    Tb[:3, 3] = [0.006, -0.004, 0.003]
    fa, fb = _render(Ta, K, h, w), _render(Tb, K, h, w)
    return fa, fb, np.linalg.inv(Tb) @ Ta  # T_b_a


def test_subpixel_target_beats_nearest_pixel_lookup(plane_pair):
    """Exact data: Open3D's own loop (nearest target pixel) is off by a fraction of a pixel; the
    pyramid engine with upsampled targets is several times closer."""
    fa, fb, T_true = plane_pair
    crit = {"min_fitness": 0.0}
    rel_o3d = create("rgbd", engine="open3d", criteria=crit).estimate(fa, fb)
    rel_new = create("rgbd", criteria=crit).estimate(fa, fb)
    assert rel_o3d.valid and rel_new.valid, (rel_o3d.reason, rel_new.reason)
    e_o3d = pose_difference(T_true, rel_o3d.T_b_a)[0]
    e_new = pose_difference(T_true, rel_new.T_b_a)[0]
    assert e_new < 1e-3, f"pyramid engine {e_new * 1000:.2f} mm off"
    assert e_new < 0.3 * e_o3d, f"pyramid {e_new * 1000:.3f} mm vs open3d {e_o3d * 1000:.3f} mm"


def test_pyramid_engine_options():
    src = create("rgbd")
    assert src.engine == "pyramid" and src.target_upsample == (1, 2, 4) and src.source_stride == (1, 1, 1)
    assert create("rgbd", source_stride=2).source_stride == (1, 1, 2)
    assert create("rgbd", engine="open3d").target_upsample == (1, 1, 1)
    assert create("rgbd", method="PointToPlane").engine == "open3d"
    with pytest.raises(ConfigError, match="engine"):
        create("rgbd", engine="cuda")
    with pytest.raises(ConfigError, match="target_upsample"):
        create("rgbd", target_upsample=[1, 2])


def test_dropped_targets_rebuild_identically(plane_pair):
    """Recycled (pooled) target buffers hold the same images as fresh ones."""
    from odometry.prep import prepare
    from odometry.pyramid import register_multiscale

    fa, fb, T_true = plane_pair
    ya, yb = prepare(fa).pyramid(3, 3.0, 0.14), prepare(fb).pyramid(3, 3.0, 0.14)
    grab = lambda t: [np.array(x.numpy()) for x in (t.depth, t.gray, t.depth_dx, t.depth_dy, t.gray_dx, t.gray_dy)]  # noqa: E731
    first = grab(yb.target(2, 4))
    yb.drop_targets()
    other = prepare(fa).pyramid(3, 3.0, 0.14)
    other.target(2, 4)  # takes pooled buffers, returns them when it goes
    del other
    again = grab(yb.target(2, 4))
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(first, again))
    T, n = register_multiscale(ya, yb, np.eye(4), (20, 10, 5), "Hybrid", (1, 2, 4), (1, 1, 2), 0.07, 0.05, 0.1)
    # Open3D's reductions are not bit-reproducible run to run (~1e-5): compare with the truth
    assert n == 35 and pose_difference(T_true, T)[0] < 1e-3  # T maps a (source) into b (target)
