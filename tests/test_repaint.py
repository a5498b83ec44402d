"""Table repainting (adapt.mvss.repaint): only the pseudo-label table changes, deterministically."""
import numpy as np
import torch

from adapt.mvss.repaint import PATTERNS, pattern_values, repaint_table, table_region


K = np.array([[60.0, 0, 25.0], [0, 60.0, 20.0], [0, 0, 1]])


def _plane_view(h: int = 40, w: int = 50):
    """A view of a plane at 0.5 m with a raised 10 x 10 box (label 1), a depth hole on the plane and an
    ignored corner."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.full((h, w), 0.5)
    z[15:25, 20:30] = 0.45
    xyz = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
    valid = np.ones((h, w), bool)
    valid[30:34, 5:9] = False                                          # a hole in the table's depth
    xyz[~valid] = 0
    labels = np.zeros((h, w), np.int64)
    labels[15:25, 20:30] = 1
    labels[0, :5] = -1
    rgb = torch.full((3, h, w), 0.1)
    return rgb, xyz, valid, labels


def test_table_region_is_the_labelled_plane_and_its_holes():
    rgb, xyz, valid, labels = _plane_view()
    xyz[35, 40, 2] = 0.4                                               # raised background: not table
    mask, points = table_region(xyz, valid, labels, K)
    assert not mask[15:25, 20:30].any() and not mask[0, :5].any() and not mask[35, 40]
    assert mask[30:34, 5:9].all() and mask[5, 45]
    # a hole's points are its rays on the plane
    assert np.allclose(points[31, 6], [(6 - 25) * 0.5 / 60, (31 - 20) * 0.5 / 60, 0.5], atol=1e-4)
    empty, _ = table_region(xyz, valid, np.ones_like(labels), K)       # no background: nothing to paint
    assert not empty.any()


def test_repaint_changes_the_table_only_and_repeats_for_a_seed():
    rgb, xyz, valid, labels = _plane_view()
    m, points = table_region(xyz, valid, labels, K)
    a = repaint_table(rgb, points, m, np.random.default_rng(3))
    b = repaint_table(rgb, points, m, np.random.default_rng(3))
    assert torch.equal(a, b)
    mt = torch.from_numpy(m)
    assert torch.equal(a[:, ~mt], rgb[:, ~mt])
    assert (a[:, mt] != rgb[:, mt]).any()
    assert torch.equal(rgb, torch.full_like(rgb, 0.1))                 # the input itself is untouched
    assert not torch.equal(a, repaint_table(rgb, points, m, np.random.default_rng(4)))


def test_replay_repaints_only_the_labelled_table():
    from adapt.mvss.replay import repaint_batch

    rgb, xyz, valid, labels = _plane_view()
    batch = {"rgb": torch.stack([rgb, rgb]), "xyz": torch.from_numpy(xyz.transpose(2, 0, 1)).float()[None].repeat(2, 1, 1, 1),
             "valid": torch.from_numpy(valid)[None].repeat(2, 1, 1), "labels": torch.from_numpy(labels)[None].repeat(2, 1, 1),
             "K": torch.from_numpy(K).float()[None].repeat(2, 1, 1)}
    out = repaint_batch(batch, 1.0, np.random.default_rng(0))
    assert torch.equal(out[:, :, 15:25, 20:30], batch["rgb"][:, :, 15:25, 20:30])
    assert not torch.equal(out, batch["rgb"])
    assert torch.equal(repaint_batch(batch, 0.0, np.random.default_rng(0)), batch["rgb"])


def test_patterns_are_two_toned_on_a_plane():
    rng = np.random.default_rng(0)
    pts = np.stack(np.meshgrid(np.linspace(0, 0.5, 60), np.linspace(0, 0.5, 60), [0.5]), -1).reshape(-1, 3)
    for kind in PATTERNS:
        t = pattern_values(pts, kind, rng)
        assert t.min() >= 0 and t.max() <= 1
        if kind in ("stripes", "checker"):
            assert set(np.unique(t)) == {0.0, 1.0}
        if kind == "flat":
            assert np.all(t == 0)
