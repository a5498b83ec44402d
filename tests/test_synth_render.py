"""Synthetic generator: determinism, label/depth sanity, multi-view geometry, domain differences."""
from __future__ import annotations

import numpy as np
import pytest

from mvss_geo.errors import ConfigError
from mvss_geo.synth import PRETRAIN_FAMILIES, SynthConfig, render_pretrain_view, render_scene, sample_scene
from mvss_geo.synth.raycast import cast_adaptive, cast_full
from mvss_geo.synth.renderer import SceneRenderer
from mvss_geo.synth.textures import FLAT

from seg_helpers import warped_label_agreement

SIZE = (64, 48)
TARGET = SynthConfig.for_domain("target")
PRETRAIN = SynthConfig.for_domain("pretrain")


@pytest.fixture(scope="module")
def target_frames():
    return render_scene(TARGET, seed=11, frames=8, size=SIZE)


@pytest.fixture(scope="module")
def target_frames_clean():
    return render_scene(TARGET, seed=11, frames=8, size=SIZE, clean_depth=True)


def test_same_seed_same_frames(target_frames):
    again = render_scene(TARGET, seed=11, frames=8, size=SIZE)
    for a, b in zip(target_frames, again):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.T_world_cam, b.T_world_cam)
    other = render_scene(TARGET, seed=12, frames=1, size=SIZE)[0]
    assert not np.array_equal(other.rgb, target_frames[0].rgb)


def test_labels_and_depth_are_consistent(target_frames, target_frames_clean):
    scene = sample_scene(TARGET, 11)
    assert 4 <= len(scene.objects) <= 12
    n = len(scene.objects)
    seen = set()
    for f, c in zip(target_frames, target_frames_clean):
        assert f.labels.dtype == np.int32 and f.labels.min() >= 0 and f.labels.max() <= n
        seen |= set(np.unique(f.labels).tolist())
        assert (f.labels == 0).any()  # table/floor visible
        # clean depth: every ray hits the table, the floor or an object, within the room
        assert (c.depth_m > 0.05).all() and c.depth_m.max() < 4.0
        obj = c.depth_m[f.labels > 0]
        assert obj.size and 0.15 < obj.min() and obj.max() < 1.5
        # the sensor model only removes depth or moves it a little
        z = c.depth_m[f.depth_m > 0]
        sigma = TARGET.depth_noise_base_m + TARGET.depth_noise_z2 * z ** 2
        step = z ** 2 / (TARGET.fx * TARGET.baseline_m) * TARGET.disparity_step_px  # quantisation
        assert (np.abs(f.depth_m[f.depth_m > 0] - z) < 6 * sigma + step).all()
        # camera 0.4-1.0 m from the table centre (plus look-at offset and jitter)
        assert 0.33 < np.linalg.norm(f.T_world_cam[:3, 3]) < 1.1
    assert len(seen - {0}) >= 2


def test_poses_reproject_labels_across_views(target_frames, target_frames_clean):
    """Ground-truth poses + clean depth: warped labels agree with the other view's labels."""
    clean = warped_label_agreement(target_frames_clean, 0.005, 0.005)
    assert clean.min() > 0.98, clean
    # same check on the sensor depth (noise, holes, quantisation) with the default tolerance
    noisy = warped_label_agreement(target_frames, 0.02, 0.03)
    assert noisy.min() > 0.93, noisy


def test_domains_differ_as_configured(target_frames, target_frames_clean):
    assert not PRETRAIN.sensor and not PRETRAIN.textures and PRETRAIN.trajectory == "random"
    assert TARGET.sensor and TARGET.textures and TARGET.trajectory == "arc"
    assert set(PRETRAIN.families) != set(TARGET.families)
    p_scene = sample_scene(PRETRAIN, 5)
    assert {o.family for o in p_scene.objects} <= set(PRETRAIN_FAMILIES)
    assert all(p.material.kind == FLAT for o in p_scene.objects for p in o.parts)
    t_scene = sample_scene(TARGET, 5)
    assert any(p.material.kind != FLAT for o in t_scene.objects for p in o.parts)
    # pretrain depth is clean, target depth has holes and noise
    view = render_pretrain_view(PRETRAIN, 5, size=SIZE)
    assert (view.depth_m > 0).all()
    holes = np.mean([(f.depth_m == 0).mean() for f in target_frames])
    assert holes > 0.01
    diff = np.concatenate([(f.depth_m - c.depth_m)[f.depth_m > 0] for f, c in zip(target_frames, target_frames_clean)])
    assert np.abs(diff).mean() > 1e-4

    # texture: colour changes between horizontal neighbours of one surface (same label, similar depth)
    def busy(frames):
        out = []
        for f in frames:
            same = (f.labels[:, 1:] == f.labels[:, :-1]) & (np.abs(np.diff(f.depth_m, axis=1)) < 0.003)
            d = np.abs(np.diff(f.rgb.astype(int), axis=1)).max(axis=2)
            out.append((d[same] > 25).mean())
        return float(np.mean(out))
    pre = [render_pretrain_view(PRETRAIN, s, size=SIZE) for s in range(4)]
    assert busy(target_frames_clean) > 2 * busy(pre) + 0.01


def test_pretrain_views_are_independent():
    a, b = (render_pretrain_view(PRETRAIN, s, size=SIZE) for s in (1, 2))
    assert not np.allclose(a.T_world_cam, b.T_world_cam)
    frames = render_scene(PRETRAIN, 3, frames=3, size=SIZE)
    dists = [np.linalg.norm(frames[i].T_world_cam[:3, 3] - frames[i + 1].T_world_cam[:3, 3]) for i in range(2)]
    assert min(dists) > 0.02  # random views, not a smooth path


def test_adaptive_ray_casting_matches_full():
    cfg = TARGET.replace(table_texture=False)  # no texture baking: faster, same geometry
    w, h = 323, 241  # odd sizes: the coarse grids do not tile the image exactly
    r = SceneRenderer(sample_scene(cfg, 4), cfg, w, h)
    T = render_scene(TARGET, 4, frames=1, size=SIZE)[0].T_world_cam
    dirs = (r._dirs_cam @ T[:3, :3].T.astype(np.float32)).reshape(h, w, 3)
    o = T[:3, 3].astype(np.float32)
    full = cast_full(r._rc, o, dirs)
    hit = np.isfinite(full.t)
    for levels in (1, 2):
        fast = cast_adaptive(r._rc, o, dirs, levels=levels)
        assert (full.gid != fast.gid).mean() < 1e-3
        assert (np.abs(full.t[hit] - fast.t[hit]) < 1e-4).mean() > 0.999
        # normals may differ on pixels exactly on an edge between two triangles
        assert (np.abs(full.n_dot_d - fast.n_dot_d)[hit] > 1e-3).mean() < 1e-2
    # the renderer's form: planar directions, no per-pixel normals, n . light: the same hits
    light = np.array([0.3, -0.2, 0.9], np.float32) / np.linalg.norm([0.3, -0.2, 0.9])
    ref = cast_adaptive(r._rc, o, dirs, levels=2)
    fast = cast_adaptive(r._rc, o, np.ascontiguousarray(np.moveaxis(dirs, -1, 0)), levels=2, light=light,
                         normals=False, planar=True)
    assert fast.normal is None and np.array_equal(fast.gid, ref.gid)
    assert np.array_equal(fast.t, ref.t) and np.array_equal(fast.n_dot_d, ref.n_dot_d)
    assert np.allclose(fast.n_dot_l, ref.normal @ light, atol=1e-6)


def test_config_rejects_unknown_and_bad_options():
    with pytest.raises(ConfigError, match="unknown option"):
        SynthConfig.for_domain("target", textrues=False)
    with pytest.raises(ConfigError, match="families"):
        SynthConfig.for_domain("pretrain", families=("teapot",))
    with pytest.raises(ConfigError, match="low <= high"):
        TARGET.replace(radius_m=(1.0, 0.5))
    cfg = TARGET.replace(textures=False, holes=[0, 0])
    assert cfg.holes == (0, 0) and not cfg.textures and cfg.digest() != TARGET.digest()
    assert SynthConfig.from_dict(cfg.to_dict()) == cfg


def test_table_lookup_by_warp_matches_per_hit_lookup():
    """The renderer looks the baked table texture up for all pixels by a perspective warp; the same texels
    as looking up each hit point (all but texel-boundary ties)."""
    r = SceneRenderer(sample_scene(TARGET, 6), TARGET, *SIZE)
    T = render_scene(TARGET, 6, frames=1, size=SIZE)[0].T_world_cam
    R, o = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    dirs = r._world_dirs(R)
    hits = cast_adaptive(r._rc, o, dirs, planar=True, normals=False)
    g = np.minimum(hits.gid.reshape(-1), len(r.instance_of_geometry) - 1).astype(np.intp)
    t = np.where(np.isfinite(hits.t), hits.t, 0).reshape(-1)
    ref = r.materials.albedo(g, o, dirs.reshape(3, -1), t, planar=True)
    warp = r.materials.albedo(g, o, dirs.reshape(3, -1), t, planar=True, camera=(R.astype(np.float64) @ r._K_inv, *SIZE))
    assert (g == 0).mean() > 0.2  # the table is in view
    assert (np.abs(ref - warp).max(axis=1) > 1e-3).mean() < 0.01
