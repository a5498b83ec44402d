"""Overlap / Boundary P/R/F: hand-computed cases, edge cases, and a literal per-object reference."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.optimize import linear_sum_assignment

from mvss_geo.errors import DataError
from mvss_geo.metrics import segmentation_prf
from mvss_geo.metrics.segmentation import boundary_radius, disk, seg2bmap


def rect(r0, r1, c0, c1, lab=1, img=None, shape=(20, 20)):
    """Label a rectangle rows r0..r1, cols c0..c1 (inclusive)."""
    img = np.zeros(shape, np.int32) if img is None else img
    img[r0:r1 + 1, c0:c1 + 1] = lab
    return img


def test_boundary_map_and_radius():
    # DAVIS: a pixel is boundary when it differs from its right, lower or lower-right neighbour.
    m = rect(1, 2, 1, 2, shape=(5, 5)).astype(bool)
    expected = np.array([[1, 1, 1, 0, 0],   # row 0: lower / lower-right neighbours are object
                         [1, 0, 1, 0, 0],   # (1,0) right is object; (1,1) all neighbours object; (1,2) right is bg
                         [1, 1, 1, 0, 0],   # row 2: lower neighbours are background
                         [0, 0, 0, 0, 0],
                         [0, 0, 0, 0, 0]], bool)
    np.testing.assert_array_equal(seg2bmap(m), expected)
    # a 4 x 10 rectangle away from the border has 2h + 2w = 28 boundary pixels
    assert seg2bmap(rect(5, 8, 5, 14)).sum() == 28
    assert boundary_radius((480, 640)) == 3 and boundary_radius((20, 20)) == 1
    assert disk(1).tolist() == [[0, 1, 0], [1, 1, 1], [0, 1, 0]]


def test_perfect_and_empty_cases():
    g = rect(5, 8, 5, 14)
    g = rect(12, 16, 2, 6, 2, g)
    s = segmentation_prf(g, g * 7)  # label values do not matter
    assert (s.overlap_p, s.overlap_r, s.overlap_f, s.boundary_f, s.share_f75) == (1, 1, 1, 1, 1)
    empty = np.zeros_like(g)
    s = segmentation_prf(g, empty)  # no prediction
    assert (s.overlap_p, s.overlap_r, s.overlap_f) == (1, 0, 0) and (s.boundary_p, s.boundary_r, s.boundary_f) == (1, 0, 0)
    assert s.share_f75 == 0
    s = segmentation_prf(empty, g)  # no ground truth
    assert (s.overlap_p, s.overlap_r, s.overlap_f) == (0, 1, 0) and (s.boundary_p, s.boundary_r, s.boundary_f) == (0, 1, 0)
    assert math.isnan(s.share_f75)
    s = segmentation_prf(empty, empty)
    assert (s.overlap_p, s.overlap_r, s.overlap_f, s.boundary_p, s.boundary_r, s.boundary_f) == (1,) * 6


def test_split_object():
    # GT: one 4 x 10 object (rows 5-8, cols 5-14, 40 px). Prediction splits it into cols 5-10 (24 px, label 1)
    # and cols 11-14 (16 px, label 2). F(G,P1): p = 1, r = 0.6 -> 0.75; F(G,P2): r = 0.4 -> 0.571: P1 matched.
    g = rect(5, 8, 5, 14)
    p = rect(5, 8, 11, 14, 2, rect(5, 8, 5, 10))
    s = segmentation_prf(g, p)
    # overlap: P = 24 / 40 predicted pixels, R = 24 / 40 GT pixels
    assert s.overlap_p == pytest.approx(0.6) and s.overlap_r == pytest.approx(0.6) and s.overlap_f == pytest.approx(0.6)
    assert s.share_f75 == 0  # F = 0.75 exactly is not > 0.75
    # boundary (r = ceil(0.003 * 28.3) = 1, plus-shaped disk):
    # B(G): col 4 rows 4-8, row 4 cols 4-14, row 8 cols 5-14, col 14 rows 5-7 (28 px);
    # B(P1) (20 px): col 4 rows 4-8, row 4 cols 4-10, row 8 cols 5-10, col 10 rows 5-7; B(P2): 16 px.
    # prec_tp: B(P1) within 1 px of B(G): all but (6,10) -> 19;  P = 19 / (20 + 16)
    # rec_tp: B(G) within 1 px of B(P1): col 4 (5) + row 4 cols 5-11 (7) + row 8 cols 5-11 (7) -> 19; R = 19 / 28
    assert s.boundary_p == pytest.approx(19 / 36)
    assert s.boundary_r == pytest.approx(19 / 28)
    assert s.boundary_f == pytest.approx(2 * 19 / (36 + 28))


def test_merged_objects():
    # GT: two 4 x 4 objects (16 px each); the prediction is one object covering both (32 px).
    # F(G_i, P) = 2 * 0.5 * 1 / 1.5 = 2/3 each; one pair is matched.
    g = rect(5, 8, 10, 13, 2, rect(5, 8, 2, 5))
    p = (g > 0).astype(np.int32)
    s = segmentation_prf(g, p)
    assert s.overlap_p == pytest.approx(16 / 32)  # matched tp / all predicted pixels
    assert s.overlap_r == pytest.approx(16 / 32)  # matched tp / all GT pixels
    assert s.overlap_f == pytest.approx(0.5)
    assert s.share_f75 == 0 and s.n_gt == 2 and s.n_pred == 1


def test_shifted_mask():
    # GT rows 5-8 cols 5-14; prediction shifted right by 2 columns (cols 7-16): tp = 4 * 8 = 32 of 40 each way.
    g = rect(5, 8, 5, 14)
    p = rect(5, 8, 7, 16)
    s = segmentation_prf(g, p)
    assert s.overlap_p == pytest.approx(0.8) and s.overlap_r == pytest.approx(0.8) and s.overlap_f == pytest.approx(0.8)
    assert s.share_f75 == 1  # 0.8 > 0.75
    # B(P) (28 px): col 6 rows 4-8, row 4 cols 7-16, row 8 cols 7-16, col 16 rows 5-7.
    # prec_tp: col 6 all but (6,6) (4) + row 4 cols 7-15 (9) + row 8 cols 7-15 (9) = 22
    # rec_tp: row 4 cols 5-14 (10) + row 8 cols 5-14 (10) + (5,14), (7,14) next to rows 4/8 of B(P) (2) = 22
    assert s.boundary_p == pytest.approx(22 / 28)
    assert s.boundary_r == pytest.approx(22 / 28)
    assert s.boundary_f == pytest.approx(22 / 28)


def test_hungarian_keeps_zero_F_pairs_and_ignore_label():
    # two GT objects, two predictions, one of them far from everything: the pair at F = 0 still counts
    g = rect(10, 14, 10, 14, 2, rect(0, 4, 0, 4))
    p = rect(15, 19, 15, 19, 2, rect(0, 4, 0, 4))
    s = segmentation_prf(g, p)
    assert s.overlap_p == pytest.approx(25 / 50) and s.overlap_r == pytest.approx(25 / 50)
    assert s.share_f75 == 0.5
    # GT -1 pixels are removed from both images
    g2 = g.copy()
    g2[15:20, 15:20] = -1
    s2 = segmentation_prf(g2, p)
    assert s2.overlap_p == pytest.approx(1.0) and s2.overlap_r == pytest.approx(0.5) and s2.n_pred == 1


def test_mean_over_images_is_plain_mean():
    g = rect(5, 8, 5, 14)
    s = segmentation_prf([g, g], [g, rect(5, 8, 7, 16)])
    assert s.n_images == 2
    assert s.overlap_p == pytest.approx((1 + 0.8) / 2) and s.overlap_f == pytest.approx((1 + 0.8) / 2)
    assert s.boundary_f == pytest.approx((1 + 22 / 28) / 2)
    # share over images with GT only
    s = segmentation_prf([g, np.zeros_like(g)], [g, g])
    assert s.share_f75 == 1.0 and s.overlap_f == pytest.approx(0.5)
    with pytest.raises(DataError, match="2 GT images but 1 predictions"):
        segmentation_prf([g, g], [g])
    with pytest.raises(DataError, match="must be equal H x W"):
        segmentation_prf(g, g[:10])
    with pytest.raises(DataError, match="integers"):
        segmentation_prf(g * 0.5, g)


# ------------------------------------------------------ literal reference
def _naive_bmap(mask):
    h, w = mask.shape
    b = np.zeros_like(mask, dtype=bool)
    for r in range(h):
        for c in range(w):
            nb = [(r, c + 1), (r + 1, c), (r + 1, c + 1)]
            b[r, c] = any(mask[y, x] != mask[r, c] for y, x in nb if y < h and x < w)
    return b


def naive_metrics(gt, pred, radius):
    gl = [k for k in np.unique(gt) if k > 0]
    pl = [k for k in np.unique(pred) if k > 0]
    F = np.zeros((len(gl), len(pl)))
    TP = np.zeros_like(F)
    for i, a in enumerate(gl):
        for j, b in enumerate(pl):
            tp = np.sum((gt == a) & (pred == b))
            p, r = tp / np.sum(pred == b), tp / np.sum(gt == a)
            TP[i, j], F[i, j] = tp, (2 * p * r / (p + r) if p + r else 0)
    rows, cols = linear_sum_assignment(F, maximize=True)
    op = TP[rows, cols].sum() / np.sum(pred > 0)
    orr = TP[rows, cols].sum() / np.sum(gt > 0)
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    se = x * x + y * y <= radius * radius
    bp = bg = 0
    for i, j in zip(rows, cols):
        B_g, B_p = _naive_bmap(gt == gl[i]), _naive_bmap(pred == pl[j])
        bp += np.sum(B_p & binary_dilation(B_g, se))
        bg += np.sum(B_g & binary_dilation(B_p, se))
    n_bp = sum(_naive_bmap(pred == b).sum() for b in pl)
    n_bg = sum(_naive_bmap(gt == a).sum() for a in gl)
    return op, orr, bp / n_bp, bg / n_bg, np.mean(F[rows, cols] > 0.75) * len(rows) / len(gl)


def test_against_literal_reference_on_random_scenes():
    rng = np.random.default_rng(3)
    for trial in range(4):
        shape = (30, 40)
        g = np.zeros(shape, np.int32)
        p = np.zeros(shape, np.int32)
        for k in range(1, 5):
            r, c = rng.integers(-3, 25), rng.integers(-3, 35)  # some touch the image border
            hh, ww = rng.integers(3, 12, 2)
            g[max(r, 0):r + hh, max(c, 0):c + ww] = k
            dr, dc = rng.integers(-2, 3, 2)
            p[max(r + dr, 0):r + dr + hh, max(c + dc, 0):c + dc + ww] = 10 + (k % 3)  # merges some
        op, orr, bp, br, share = naive_metrics(g, p, radius=boundary_radius(shape))
        s = segmentation_prf(g, p)
        assert s.overlap_p == pytest.approx(op, abs=1e-12) and s.overlap_r == pytest.approx(orr, abs=1e-12)
        assert s.boundary_p == pytest.approx(bp, abs=1e-12) and s.boundary_r == pytest.approx(br, abs=1e-12)
        assert s.share_f75 == pytest.approx(share, abs=1e-12)
        # a larger tolerance (3 px as at 640x480) through bound_th in pixels
        op, orr, bp, br, _ = naive_metrics(g, p, radius=3)
        s3 = segmentation_prf(g, p, bound_th=3)
        assert s3.boundary_p == pytest.approx(bp, abs=1e-12) and s3.boundary_r == pytest.approx(br, abs=1e-12)
