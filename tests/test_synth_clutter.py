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
from mvss_geo.synth.clutter import CONTACT_GAP_M, GAP_M, surface_samples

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


def _closest_approach(a: o3d.geometry.TriangleMesh, b: o3d.geometry.TriangleMesh, spacing: float) -> float:
    """Smallest distance (m) between the surfaces of a and b, from samples `spacing` apart on each (within
    the overlap of their bounding boxes) against the other's triangles; inf when the boxes are apart.
    Surfaces that cross come within 0.71 x spacing of each other's samples."""
    lo = np.maximum(a.get_min_bound(), b.get_min_bound()) - 0.002
    hi = np.minimum(a.get_max_bound(), b.get_max_bound()) + 0.002
    if (lo > hi).any():
        return np.inf
    best = np.inf
    for m, other in ((a, b), (b, a)):
        pts = surface_samples(m, spacing)
        pts = pts[((pts >= lo) & (pts <= hi)).all(axis=1)]
        if len(pts):
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(other))
            best = min(best, float(rc.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy().min()))
    return best


def test_no_two_objects_interpenetrate(scenes):
    """Exact meshes, 0.25 mm samples: no two surfaces come within 0.2 mm (crossing surfaces would come
    within 0.18 mm), none passes through the table."""
    spacing, min_gap = 0.00025, 0.0002
    for scene in scenes:
        meshes = [_posed_mesh(o) for o in scene.objects]
        assert all(m.get_min_bound()[2] > 0.0 for m in meshes)  # above the table top (z = 0)
        for i in range(len(meshes)):
            for j in range(i + 1, len(meshes)):
                gap = _closest_approach(meshes[i], meshes[j], spacing)
                assert gap >= min_gap, (f"seed {scene.seed}: objects {i + 1} ({scene.objects[i].family}) and {j + 1} "
                                        f"({scene.objects[j].family}) come {gap * 1000:.2f} mm close")
    # the check sees an interpenetration: an object and a copy of it moved 3 mm sideways
    m = meshes[0]
    assert _closest_approach(m, o3d.geometry.TriangleMesh(m).translate((0.003, 0.0, 0.0)), spacing) < min_gap


def test_slid_objects_touch_within_a_millimetre(scenes):
    """Objects slid into contact (touch, packed) close the height field's cell gap: their nearest
    neighbour (the tray included) is about CONTACT_GAP_M away, not the 1-5 mm of whole cells."""
    gaps = []
    for scene in scenes:
        meshes = [_posed_mesh(o) for o in scene.objects]
        for i, o in enumerate(scene.objects):
            if o.placement in ("touch", "packed"):
                gaps.append(min(_closest_approach(meshes[i], meshes[j], 0.0004) for j in range(len(meshes)) if j != i))
    gaps = np.array(gaps)
    assert len(gaps) >= 4
    assert np.median(gaps) <= CONTACT_GAP_M + 0.0003, gaps
    assert (gaps <= 0.0015).mean() >= 0.8, gaps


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


def test_an_open_mug_wall_is_in_the_height_maps():
    """The wall of an open mug has no thickness, so vertical rays pass beside it; its cells must still
    hold the rim's height, or a neighbour is placed through the wall."""
    from mvss_geo.synth.clutter import CELL_M, Shape
    from mvss_geo.synth.shapes import mug

    parts = mug(np.random.default_rng(3))
    body = np.asarray(parts[0][0].vertices)
    r, h = float(np.hypot(body[:, 0], body[:, 1]).max()), float(body[:, 2].max())
    maps = Shape(parts).maps(np.eye(3))
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    cols = np.floor(r * np.cos(angles) / CELL_M).astype(int) + maps.m
    rows = np.floor(r * np.sin(angles) / CELL_M).astype(int) + maps.m
    assert (maps.top[rows, cols] >= h - 0.001).all()
    # inside the wall the map sees the mug's inner bottom, far below the rim
    assert maps.top[maps.m, maps.m] < h / 2
