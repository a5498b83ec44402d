"""Clutter domain: contact without interpenetration, objects that touch, masks agree with depth, determinism, CLI."""
from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

from adapt.cli import main
from mvss_geo.datasets import open_sequence
from mvss_geo.datasets.graspnet_writer import scene_seed
from mvss_geo.synth import SynthConfig, render_scene, sample_scene
from mvss_geo.synth.clutter import GAP_M

from seg_helpers import warped_label_agreement

SIZE = (64, 48)
CLUTTER = SynthConfig.for_domain("clutter")
SEEDS = (0, 2)


def _posed_mesh(obj) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh()
    for part in obj.parts:
        mesh += o3d.geometry.TriangleMesh(part.mesh).transform(obj.T_world_obj)
    return mesh


@pytest.fixture(scope="module")
def scenes():
    return [sample_scene(CLUTTER, s) for s in SEEDS]


@pytest.fixture(scope="module")
def frames():
    return render_scene(CLUTTER, seed=3, frames=8, size=SIZE), render_scene(CLUTTER, seed=3, frames=8, size=SIZE,
                                                                              clean_depth=True)


@pytest.fixture(scope="module")
def scene3():
    return sample_scene(CLUTTER, 3)


def _surface_points(mesh: o3d.geometry.TriangleMesh, spacing: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points on the triangles (barycentric grids finer than `spacing`) inside the box lo..hi."""
    v, tri = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    keep = ((np.minimum(np.minimum(a, b), c) <= hi) & (np.maximum(np.maximum(a, b), c) >= lo)).all(axis=1)
    a, b, c = a[keep], b[keep], c[keep]
    edge = np.max([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], axis=0)
    n = np.ceil(edge / spacing).astype(int) + 1
    out = []
    for k in np.unique(n):  # one barycentric grid per subdivision count
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
        sel = i + j <= k
        u, w = i[sel] / k, j[sel] / k
        m = n == k
        pts = a[m, None] + u[None, :, None] * (b[m, None] - a[m, None]) + w[None, :, None] * (c[m, None] - a[m, None])
        out.append(pts.reshape(-1, 3))
    pts = np.concatenate(out) if out else np.zeros((0, 3))
    return pts[((pts >= lo) & (pts <= hi)).all(axis=1)]


def _shared_voxels(a: o3d.geometry.TriangleMesh, b: o3d.geometry.TriangleMesh, voxel: float) -> int:
    """Number of voxels (of size `voxel`, on a common grid) that both surfaces pass through."""
    lo = np.maximum(a.get_min_bound(), b.get_min_bound()) - voxel
    hi = np.minimum(a.get_max_bound(), b.get_max_bound()) + voxel
    if (lo > hi).any():
        return 0
    keys = []
    for m in (a, b):
        c = np.floor(_surface_points(m, 0.7 * voxel, lo, hi) / voxel).astype(np.int64) + 2 ** 20
        keys.append((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2])
    return len(np.intersect1d(keys[0], keys[1]))


def test_no_two_objects_share_a_voxel(scenes):
    """1 mm surface voxels: touching objects keep a gap, none passes through another or the table."""
    voxel = 0.001
    for scene in scenes:
        meshes = [_posed_mesh(o) for o in scene.objects]
        assert all(m.get_min_bound()[2] > 0.0 for m in meshes)  # above the table top (z = 0)
        for i in range(len(meshes)):
            for j in range(i + 1, len(meshes)):
                shared = _shared_voxels(meshes[i], meshes[j], voxel)
                assert not shared, (f"seed {scene.seed}: objects {i + 1} ({scene.objects[i].family}) and {j + 1} "
                                    f"({scene.objects[j].family}) share {shared} voxels")
    # the check sees an interpenetration: an object and a copy of it moved 3 mm sideways
    m = meshes[0]
    assert _shared_voxels(m, o3d.geometry.TriangleMesh(m).translate((0.003, 0.0, 0.0)), voxel) > 0


def test_objects_touch_stack_lean_and_fill_a_tray(scenes):
    """Most objects are within a few millimetres of another; the contact modes all occur."""
    families = set()
    stacked = 0
    for scene in scenes:
        assert CLUTTER.min_objects - 3 <= len(scene.objects) <= CLUTTER.max_objects
        meshes = [_posed_mesh(o) for o in scene.objects]
        touching = np.zeros(len(meshes), bool)
        for i, a in enumerate(meshes):
            rc = o3d.t.geometry.RaycastingScene()
            for j, b in enumerate(meshes):
                if j != i:
                    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(b))
            pts = np.asarray(a.subdivide_midpoint(2).vertices, dtype=np.float32)
            touching[i] = rc.compute_distance(o3d.core.Tensor(pts)).numpy().min() < 0.006
        assert touching.mean() >= 0.6, f"seed {scene.seed}: only {touching.sum()} of {len(meshes)} objects touch"
        families |= {o.family for o in scene.objects}
        stacked += sum(o.position[2] > 0.005 for o in scene.objects)   # resting on another object
    assert stacked >= 3
    assert {"tray", "book", "plate"} & families


def test_contact_modes_over_seeds():
    """Over a few seeds every contact mode occurs, two levels at most."""
    from mvss_geo.synth.clutter import place_clutter
    from mvss_geo.synth.scene import LIFT_M

    modes, levels = set(), set()
    for s in range(4):
        placed = place_clutter(CLUTTER, np.random.default_rng([s, 0]), LIFT_M)
        modes |= {p.mode for p in placed}
        levels |= {p.level for p in placed}
        stacked = [p for p in placed if p.mode == "stack"]
        # a stacked object rests GAP_M above the top of what supports it
        assert all(p.position[2] >= LIFT_M + GAP_M for p in stacked)
    assert {"tray", "packed", "stack", "lean", "touch"} <= modes
    assert levels == {1, 2}  # two high at most


def test_same_seed_same_clutter(frames):
    """The same seed renders the same frames (layout included); another seed another layout."""
    again = render_scene(CLUTTER, seed=3, frames=8, size=SIZE)
    for a, b in zip(frames[0], again):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert np.array_equal(a.labels, b.labels)
    other = render_scene(CLUTTER, seed=4, frames=1, size=SIZE)[0]
    assert not np.array_equal(other.labels, frames[0][0].labels)


def test_clutter_masks_agree_with_depth_across_views(frames, scene3):
    """Ground-truth poses + depth: labels warped into another view match its labels (as for the target domain)."""
    noisy, clean = frames
    assert warped_label_agreement(clean, 0.005, 0.005).min() > 0.97
    assert warped_label_agreement(noisy, 0.02, 0.03).min() > 0.9
    for f in clean:  # several objects in view, labels within range
        assert len(np.unique(f.labels)) >= 4 and f.labels.max() <= len(scene3.objects)


def test_clutter_shares_the_target_appearance_and_sensor():
    target = SynthConfig.for_domain("target").to_dict()
    clutter = CLUTTER.to_dict()
    differ = {k for k in target if target[k] != clutter[k]}
    assert differ <= {"domain", "families", "layout", "min_objects", "max_objects", "touch_prob",
                      "clutter_half_extent_m", "tray_prob", "tray_objects", "flat_objects", "stack_prob", "lean_prob"}
    # the clutter knobs do not enter the digest of configurations that leave them at their defaults
    assert SynthConfig.for_domain("target").digest() == "d6c4051eef3b"
    assert CLUTTER.digest() != CLUTTER.replace(stack_prob=0.1).digest()


def test_cli_writes_a_clutter_dataset(tmp_path, capsys):
    root = tmp_path / "clutter"
    assert main(["synth", "--domain", "clutter", "--scenes", "1", "--frames", "2", "--width", "64", "--height", "48",
                 "--split", "heldout", "--seed", "4", "--out", str(root)]) == 0
    splits = json.loads((root / "splits.json").read_text())
    assert splits["domain"] == "clutter" and splits["splits"] == {"heldout": [100]}
    seq = open_sequence(root / "scenes" / "scene_0100")
    ref = render_scene(CLUTTER, scene_seed(4, "clutter", 100), frames=2, size=SIZE)
    assert np.array_equal(seq[1].labels, ref[1].labels) and np.array_equal(seq[1].rgb, ref[1].rgb)
    assert scene_seed(4, "clutter", 100) != scene_seed(4, "target", 100)
