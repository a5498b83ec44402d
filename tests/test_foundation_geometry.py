"""Geometry invariants and the reprojection of paper eq. 3 on scenes with a known answer."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mvss_geo.geometry import (backproject, crop_intrinsics, depth_to_points, pose_to_tum, project, relative_pose,
                               reproject, scale_intrinsics, se3, se3_inv, tum_to_pose, warp_labels)

K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
H, W = 48, 64


def random_pose(rng, n=None):
    R = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.normal(size=(3,) if n is None else (n, 3))
    if n is None:
        return se3(R, t)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t
    return T


def test_se3_inv_and_tum_roundtrip():
    rng = np.random.default_rng(0)
    T = random_pose(rng, 20)
    np.testing.assert_allclose(se3_inv(T) @ T, np.tile(np.eye(4), (20, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(se3_inv(T[3]), np.linalg.inv(T[3]), atol=1e-12)
    np.testing.assert_allclose(tum_to_pose(pose_to_tum(T)), T, atol=1e-12)
    A, B = T[0], T[1]
    np.testing.assert_allclose(relative_pose(A, B) @ se3_inv(A), se3_inv(B), atol=1e-12)


def test_backproject_project_identity():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, (H, W)).astype(np.float32)
    depth[5, 7] = 0
    xyz = backproject(depth, K)
    u, v, z = project(xyz.astype(np.float64), K)
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    ok = depth > 0
    np.testing.assert_allclose(u[ok], uu[ok], atol=1e-3)
    np.testing.assert_allclose(v[ok], vv[ok], atol=1e-3)
    np.testing.assert_allclose(z, depth)
    assert np.isnan(u[5, 7]) and np.all(xyz[5, 7] == 0)
    assert depth_to_points(depth, K).shape == (H * W - 1, 3)
    # stride-2 points are the full-resolution points at even pixels
    np.testing.assert_allclose(depth_to_points(depth, K, stride=2), xyz[::2, ::2][depth[::2, ::2] > 0], rtol=1e-5)


def test_scale_and_crop_intrinsics_move_pixels():
    X = np.array([[0.3, -0.2, 2.0]])
    u, v, _ = project(X, K)
    uc, vc, _ = project(X, crop_intrinsics(K, 10, 4))
    np.testing.assert_allclose([uc[0], vc[0]], [u[0] - 10, v[0] - 4])
    us, vs, _ = project(X, scale_intrinsics(K, 0.5, 0.5))
    np.testing.assert_allclose([us[0], vs[0]], [(u[0] + 0.5) * 0.5 - 0.5, (v[0] + 0.5) * 0.5 - 0.5])


def render_depth(T_world_cam, planes_and_boxes):
    """Ray-cast depth (z in camera) of a floor plane z_world = 0 seen from above and an axis-aligned box."""
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays_cam @ R.T  # world direction per unit camera z
    best = np.full((H, W), np.inf)
    lo, hi = planes_and_boxes
    # floor z = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -c[2] / d[..., 2]
    best = np.where((s > 0), np.minimum(best, s), best)
    # box: slab intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - c) / d
        t2 = (hi - c) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax >= tmin) & (tmin > 0)
    best = np.where(hit, np.minimum(best, tmin), best)
    best[~np.isfinite(best)] = 0
    return best.astype(np.float32)  # s is the camera z because rays have unit z


def look_down(x, y, h, tilt_deg=0.0):
    """Camera at (x, y, h) looking down -z_world (camera z = -world z), tilted about camera x."""
    R = np.diag([1.0, -1.0, -1.0]) @ Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    return se3(R, [x, y, h])


def test_reproject_box_scene_maps_to_the_right_pixels_and_masks_occlusion():
    box = (np.array([-0.15, -0.1, 0.0]), np.array([0.05, 0.1, 0.4]))
    T_w_r = look_down(-0.25, 0.0, 1.5)
    T_w_t = look_down(0.2, 0.05, 1.4, tilt_deg=5.0)
    d_r = render_depth(T_w_r, box)
    d_t = render_depth(T_w_t, box)
    T_t_r = relative_pose(T_w_r, T_w_t)
    rep = reproject(d_r, K, T_t_r, K, (H, W), depth_t=d_t)
    # expected target pixel of each source pixel, by transforming its 3D point explicitly
    P_r = backproject(d_r, K).reshape(-1, 3).astype(np.float64)
    P_t = P_r @ T_t_r[:3, :3].T + T_t_r[:3, 3]
    u_exp = K[0, 0] * P_t[:, 0] / P_t[:, 2] + K[0, 2]
    v_exp = K[1, 1] * P_t[:, 1] / P_t[:, 2] + K[1, 2]
    np.testing.assert_allclose(rep.u.ravel(), u_exp, atol=1e-3)
    np.testing.assert_allclose(rep.v.ravel(), v_exp, atol=1e-3)
    np.testing.assert_allclose(rep.z.ravel(), P_t[:, 2], atol=1e-5)
    # independent visibility: lands inside, target depth there agrees within the tolerance
    val = rep.valid
    with np.errstate(invalid="ignore"):
        ui = np.floor(u_exp + 0.5).reshape(H, W)
        vi = np.floor(v_exp + 0.5).reshape(H, W)
        in_view = (d_r > 0) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    ui_c = np.where(in_view, ui, 0).astype(int)
    vi_c = np.where(in_view, vi, 0).astype(int)
    z_t = P_t[:, 2].reshape(H, W)
    d_hit = d_t[vi_c, ui_c]
    agrees = in_view & (d_hit > 0) & (np.abs(z_t - d_hit) <= 0.02 + 0.03 * z_t)
    behind = in_view & (d_hit > 0) & (z_t > d_hit + 0.1)  # hidden behind the box in the target view
    assert val.mean() > 0.2
    assert not np.any(val & ~agrees)
    assert (val & agrees).sum() >= 0.95 * agrees.sum()
    np.testing.assert_array_equal(rep.ui[val], ui_c[val])
    assert behind.sum() > 20  # the scene does have occluded pixels...
    assert not np.any(val & behind)  # ...and none of them is valid
    out = (d_r > 0) & ~in_view
    assert out.sum() > 0 and not np.any(val & out)  # leaving the image: invalid
    assert not np.any(val & (d_r == 0))


def test_reproject_identity_and_self_occlusion_zbuffer():
    depth = np.full((H, W), 2.0, np.float32)
    rep = reproject(depth, K, np.eye(4), K, (H, W))
    assert rep.valid.all()
    np.testing.assert_array_equal(rep.ui, np.tile(np.arange(W), (H, 1)))
    # two source pixels landing on one target pixel: only the nearer one survives the z-buffer
    d = np.zeros((H, W), np.float32)
    d[10, 10] = 1.0
    d2 = d.copy()
    d2[11, 10] = 3.0  # farther point one row down: translate the camera so both meet
    # camera moves so that (10,10)@1m and (11,10)@3m coincide: dy_t such that projections match
    y1 = (10 - K[1, 2]) / K[1, 1] * 1.0
    y2 = (11 - K[1, 2]) / K[1, 1] * 3.0
    # v_t = fy * (y + ty) / z + cy equal for both: (y1 + ty)/1 = (y2 + ty)/3  ->  ty = (y2 - 3 y1) / 2
    T2 = np.eye(4)
    T2[1, 3] = (y2 - 3 * y1) / 2
    rep2 = reproject(d2, K, T2, K, (H, W))
    assert rep2.vi[10, 10] == rep2.vi[11, 10] and rep2.ui[10, 10] == rep2.ui[11, 10]
    assert rep2.valid[10, 10] and not rep2.valid[11, 10]
    lab = np.zeros((H, W), np.int32)
    lab[10, 10], lab[11, 10] = 1, 2
    warped = warp_labels(lab, rep2, (H, W))
    assert warped[rep2.vi[10, 10], rep2.ui[10, 10]] == 1 and (warped == 2).sum() == 0


def test_reproject_behind_camera_is_invalid():
    depth = np.full((H, W), 1.0, np.float32)
    T = np.eye(4)
    T[2, 3] = -2.0  # everything ends up behind the target camera
    rep = reproject(depth, K, T, K, (H, W))
    assert not rep.valid.any() and np.isnan(rep.u).all()
