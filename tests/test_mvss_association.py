"""Cross-frame association and the label-free consistency score on hand-made label images."""
import numpy as np
import pytest

from mvss_geo.association import associate, contingency
from mvss_geo.consistency import pair_consistency
from mvss_geo.geometry import se3

H, W = 48, 64
K = np.array([[60.0, 0, W / 2 - 0.5], [0, 60.0, H / 2 - 0.5], [0, 0, 1]])
Z = 2.0  # a fronto-parallel plane


def _labels() -> np.ndarray:
    lab = np.zeros((H, W), np.int32)
    lab[10:30, 10:25] = 3  # ids need not be contiguous
    lab[15:40, 35:55] = 7
    return lab


def _shift_cols(lab: np.ndarray, du: int) -> np.ndarray:
    """The same plane seen from a camera moved so that pixels move by du columns (fill 0)."""
    out = np.zeros_like(lab)
    if du < 0:
        out[:, :du] = lab[:, -du:]
    else:
        out[:, du:] = lab[:, : W - du]
    return out


def test_contingency_counts_match_a_loop():
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 4, (H, W)), rng.integers(0, 3, (H, W))
    mask = rng.random((H, W)) > 0.3
    ids_a, ids_b = np.array([1, 2, 3]), np.array([1, 2])
    c = contingency(a, b, ids_a, ids_b, mask)
    for i, x in enumerate(ids_a):
        for j, y in enumerate(ids_b):
            assert c[i, j] == np.sum((a == x) & (b == y) & mask)


def test_identity_pose_matches_every_object_with_iou_one():
    lab = _labels()
    depth = np.full((H, W), Z, np.float32)
    a = associate(lab, lab, depth, depth, K, np.eye(4), border_px=0)
    assert sorted(map(tuple, a.pairs.tolist())) == [(3, 3), (7, 7)]
    np.testing.assert_allclose(a.pair_iou, 1.0)
    np.testing.assert_allclose(a.iou_rt, a.iou_tr)
    # both views get the same consistent pseudo-labels: 0 background, 1..K pairs, nothing ignored
    assert set(np.unique(a.labels_r)) == {0, 1, 2}
    np.testing.assert_array_equal(a.labels_r, a.labels_t)
    assert not a.ignore_r.any()


def test_shifted_view_matches_swapped_ids_and_ignores_the_border():
    lab_r = _labels()
    du = -6  # camera moves +x: content moves left by fx * tx / Z = 6 px
    lab_t = _shift_cols(lab_r, du)
    lab_t = np.where(lab_t == 3, 9, np.where(lab_t == 7, 4, lab_t))  # other ids in view t
    depth = np.full((H, W), Z, np.float32)
    T_t_r = se3(np.eye(3), [-6 * Z / K[0, 0], 0, 0])
    a = associate(lab_r, lab_t, depth, depth, K, T_t_r, border_px=2)
    assert sorted(map(tuple, a.pairs.tolist())) == [(3, 9), (7, 4)]
    assert np.all(a.pair_iou > 0.95)
    # pair k has the same label in both views
    k_r = a.labels_r[20, 15]
    k_t = a.labels_t[20, 15 + du]
    assert k_r == k_t > 0
    assert a.ignore_r[:2].all() and a.ignore_t[:, -2:].all() and not a.ignore_r[20, 15]
    # the wrong pose (no motion) gives clearly lower IoU
    b = associate(lab_r, lab_t, depth, depth, K, np.eye(4), border_px=2)
    assert b.iou.max() < a.iou.max() - 0.2


def test_iou_both_directions_differ_and_direction_option():
    lab_r = _labels()
    lab_t = lab_r.copy()
    lab_t[10:30, 10:25] = 0
    lab_t[10:20, 10:25] = 3  # object 3 is half the size in t
    depth = np.full((H, W), Z, np.float32)
    a = associate(lab_r, lab_t, depth, depth, K, np.eye(4), direction="rt", border_px=0)
    i3 = list(a.ids_r).index(3)
    assert a.iou_rt[i3, i3] == pytest.approx(0.5)
    assert a.iou_tr[i3, i3] == pytest.approx(0.5)
    # occlusion-aware: part of r's object 7 is invalid depth in t -> co-visible IoU ignores it
    depth_t = depth.copy()
    depth_t[15:40, 45:55] = 0
    c = associate(lab_r, lab_r, depth, depth_t, K, np.eye(4), border_px=0)
    i7 = list(c.ids_r).index(7)
    assert c.iou_rt[i7, i7] == pytest.approx(1.0)
    assert c.iou_tr[i7, i7] == pytest.approx(1.0)
    d = associate(lab_r, lab_r, depth, depth_t, K, np.eye(4), border_px=0, covisible_only=False)
    assert d.iou_rt[i7, i7] < 0.9


def test_lambda_rejects_weak_pairs_and_ignores_unmatched():
    lab_r = np.zeros((H, W), np.int32)
    lab_r[10:30, 10:30] = 1
    lab_r[10:30, 40:60] = 2
    lab_t = np.zeros((H, W), np.int32)
    lab_t[10:30, 10:30] = 1
    lab_t[10:30, 40:44] = 2  # overlaps r's object 2 by 4 of 20 columns: IoU 0.2, below 0.25
    depth = np.full((H, W), Z, np.float32)
    a = associate(lab_r, lab_t, depth, depth, K, np.eye(4), iou_threshold=0.25, border_px=0)
    assert a.pairs.tolist() == [[1, 1]]
    assert a.rejected and a.rejected[0][:2] == (2, 2)
    assert a.ignore_r[20, 50] and a.ignore_t[20, 42]  # unmatched objects
    assert a.ignore_t[20, 50]  # where r's unmatched object projects into t
    assert a.labels_r[20, 20] == a.labels_t[20, 20] == 1 and a.labels_r[5, 5] == 0
    loose = associate(lab_r, lab_t, depth, depth, K, np.eye(4), iou_threshold=0.2, border_px=0)
    assert loose.n_matched == 2


def test_no_objects_and_bad_shapes():
    from mvss_geo.errors import DataError

    z = np.zeros((H, W), np.int32)
    depth = np.full((H, W), Z, np.float32)
    a = associate(z, z, depth, depth, K, np.eye(4))
    assert a.n_matched == 0 and a.iou.shape == (0, 0)
    with pytest.raises(DataError, match="labels_t"):
        associate(z, z[:10], depth, depth, K, np.eye(4))


def test_consistency_score_perfect_and_split():
    lab = _labels()
    depth = np.full((H, W), Z, np.float32)
    a = associate(lab, lab, depth, depth, K, np.eye(4))
    assert pair_consistency(lab, lab, a).score == pytest.approx(1.0)
    split = lab.copy()
    split[15:40, 45:55] = 8  # object 7 split in two in view t
    b = associate(lab, split, depth, depth, K, np.eye(4))
    s = pair_consistency(lab, split, b).score
    assert 0.5 < s < 0.9


def test_sequence_consistency_of_ground_truth_labels_is_high_and_drops_with_a_wrong_pose():
    from mvss_geo.consistency import sequence_consistency
    from mvss_geo.synth import SynthConfig, render_sequence

    cfg = SynthConfig.for_domain("target", sensor=False)
    seq = render_sequence(cfg.replace(arc_deg=[20.0, 30.0]), seed=3, frames=8, size=(80, 60))
    oracle = sequence_consistency(seq, lambda f: f.labels, gap=3, stride=2)
    assert len(oracle.pairs) == 3 and oracle.score > 0.9
    wrong = np.repeat(seq.gt_poses[:1], len(seq), axis=0)  # "the camera never moved"
    assert sequence_consistency(seq, lambda f: f.labels, wrong, gap=3, stride=2).score < oracle.score - 0.1
    # one blob cut at a column that moves from frame to frame: inconsistent across views
    drifting = sequence_consistency(seq, lambda f: (f.labels > 0).astype(np.int32) * (np.arange(f.width) < 40 + f.timestamp),
                                  gap=3, stride=2)
    assert drifting.score < oracle.score


def test_raised_background_is_ignored():
    from adapt.mvss.pseudo import plane_height
    from adapt.mvss.pseudo_labels import ignore_raised_background

    depth = np.full((H, W), Z, np.float32)
    depth[10:30, 10:25] = Z - 0.1  # a box standing 10 cm in front of the "table" plane
    lab = np.zeros((H, W), np.int32)
    lab[10:30, 10:25] = 1          # the box, found
    depth[35:45, 5:15] = Z - 0.05  # a second box the teacher missed (background in its labels)
    depth[2:6, 50:60] = Z + 0.2    # a hole in the table showing the floor behind it
    out = ignore_raised_background(lab, plane_height(depth, K), 0.02)
    assert (out[35:45, 5:15] == -1).all() and (out[10:30, 10:25] == 1).all()
    assert (out[2:6, 50:60] == 0).all() and (out[0:2] == 0).all()
    assert ignore_raised_background(lab, None, 0.02) is lab and ignore_raised_background(lab, depth, 0.0) is lab


def test_plane_share_is_the_table_part_of_the_view():
    from adapt.mvss.pseudo import plane_height, plane_share

    depth = np.full((H, W), Z, np.float32)
    assert plane_share(plane_height(depth, K)) > 0.99
    depth[:, : W // 2] = Z - 0.3          # half the view is something 30 cm in front of the plane
    assert abs(plane_share(plane_height(depth, K)) - 0.5) < 0.05
    assert plane_share(plane_height(np.zeros((H, W), np.float32), K)) == 0.0
