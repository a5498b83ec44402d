"""Overlap and Boundary precision / recall / F-measure of instance segmentations, exactly as
UCN / UOIS `multilabel_metrics` (REFERENCE.md section 2), vectorised.

Per image, GT objects G_i and predicted objects P_j (label 0 = background, not an object):
- tp_ij = |G_i & P_j| (contingency table by np.bincount), p = tp/|P_j|, r = tp/|G_i|,
  F_ij = 2pr/(p+r) (0 where p+r = 0);
- Hungarian matching maximising sum F_ij (min(n_gt, n_pred) pairs, kept even at F = 0);
- Overlap P = sum_matched tp / |all predicted object pixels|, R = sum_matched tp / |all GT object
  pixels|, F = 2PR/(P+R);
- Boundary: DAVIS `seg2bmap` boundary of each object mask, tolerance r = ceil(0.003 * diagonal),
  disk dilation; P = sum_matched |B(P_j) & dil(B(G_i))| / sum_j |B(P_j)|,
  R = sum_matched |B(G_i) & dil(B(P_j))| / sum_i |B(G_i)|;
- share of GT objects whose matched F_ij > 0.75 (NaN for an image without GT objects);
- no prediction: P = 1, R = 0, F = 0; no GT: P = 0, R = 1, F = 0; both empty: all 1.
Over images: the plain mean of the per-image numbers (F is not recomputed from mean P and R;
the F>0.75 share is the mean over images that have GT objects).

GT pixels labelled < 0 (ignore) are removed from both images (set to background) first.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable, Sequence, Union

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvss_geo.errors import DataError

KEYS = ("overlap_p", "overlap_r", "overlap_f", "boundary_p", "boundary_r", "boundary_f", "share_f75")


@dataclass
class SegmentationScores:
    """Overlap / Boundary P, R, F (fractions, not percent) and the share of GT objects with F > 0.75.

    For one image `n_images` is 1 and `n_gt`, `n_pred`, `n_f75` count its objects; for a dataset
    the scores are means over images and the counts are totals.
    """

    overlap_p: float
    overlap_r: float
    overlap_f: float
    boundary_p: float
    boundary_r: float
    boundary_f: float
    share_f75: float
    n_gt: int = 0
    n_pred: int = 0
    n_f75: int = 0
    n_images: int = 1

    def as_dict(self) -> dict:
        return asdict(self)


def _f(p: float, r: float) -> float:
    return float(2 * p * r / (p + r)) if p + r > 0 else 0.0


def seg2bmap(mask: np.ndarray) -> np.ndarray:
    """DAVIS boundary map of a binary mask: True where the pixel differs from its right, lower or
    lower-right neighbour; neighbours outside the image are not compared (DAVIS `seg2bmap`)."""
    seg = np.asarray(mask, dtype=bool)
    e = np.zeros_like(seg)
    s = np.zeros_like(seg)
    se = np.zeros_like(seg)
    e[:, :-1] = seg[:, 1:]
    s[:-1, :] = seg[1:, :]
    se[:-1, :-1] = seg[1:, 1:]
    b = (seg ^ e) | (seg ^ s) | (seg ^ se)
    b[-1, :] = seg[-1, :] ^ e[-1, :]
    b[:, -1] = seg[:, -1] ^ s[:, -1]
    b[-1, -1] = False
    return b


def disk(radius: int) -> np.ndarray:
    """(2r+1)^2 uint8 disk structuring element, x^2 + y^2 <= r^2 (as skimage.morphology.disk)."""
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return (x * x + y * y <= radius * radius).astype(np.uint8)


def boundary_radius(shape: tuple[int, int], bound_th: float = 0.003) -> int:
    """Tolerance in pixels: bound_th itself when >= 1, else ceil(bound_th * image diagonal)."""
    return int(bound_th) if bound_th >= 1 else int(math.ceil(bound_th * math.hypot(shape[0], shape[1])))


def _dilate(b: np.ndarray, se: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.dilate(b.astype(np.uint8), se, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def _window(boxes: list[tuple[int, int, int, int]], pad: int, shape: tuple[int, int]) -> tuple[slice, slice]:
    """Union of (r0, r1, c0, c1) boxes grown by `pad`, clipped to the image."""
    r0 = max(min(b[0] for b in boxes) - pad, 0)
    r1 = min(max(b[1] for b in boxes) + pad, shape[0])
    c0 = max(min(b[2] for b in boxes) - pad, 0)
    c1 = min(max(b[3] for b in boxes) + pad, shape[1])
    return slice(r0, r1), slice(c0, c1)


def _bboxes(idx: np.ndarray, n: int, width: int) -> list[tuple[int, int, int, int]]:
    """Bounding boxes (r0, r1, c0, c1) of labels 1..n in an index image (0 = none), vectorised."""
    flat = idx.ravel()
    pos = np.flatnonzero(flat)
    lab = flat[pos]
    rows, cols = pos // width, pos % width
    r0 = np.full(n + 1, np.iinfo(np.int64).max)
    c0 = r0.copy()
    r1 = np.full(n + 1, -1)
    c1 = r1.copy()
    np.minimum.at(r0, lab, rows)
    np.minimum.at(c0, lab, cols)
    np.maximum.at(r1, lab, rows)
    np.maximum.at(c1, lab, cols)
    return [(int(r0[k]), int(r1[k]) + 1, int(c0[k]), int(c1[k]) + 1) for k in range(1, n + 1)]


def _check(gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = np.asarray(gt)
    pred = np.asarray(pred)
    if gt.ndim != 2 or gt.shape != pred.shape:
        raise DataError(f"segmentation metric: GT {gt.shape} and prediction {pred.shape} must be equal H x W")
    if not (np.issubdtype(gt.dtype, np.integer) and np.issubdtype(pred.dtype, np.integer)):
        if not (np.array_equal(gt, np.round(gt)) and np.array_equal(pred, np.round(pred))):
            raise DataError("segmentation metric: label images must hold integers")
    gt = gt.astype(np.int64)
    pred = pred.astype(np.int64)
    ignore = gt < 0
    if ignore.any():
        gt = np.where(ignore, 0, gt)
        pred = np.where(ignore, 0, pred)
    pred = np.where(pred < 0, 0, pred)
    return gt, pred


def _image_scores(gt: np.ndarray, pred: np.ndarray, bound_th: float) -> SegmentationScores:
    gt, pred = _check(gt, pred)
    h, w = gt.shape
    # Relabel objects to 1..n (0 stays background) so the contingency table is dense.
    g_ids, g_idx = np.unique(gt, return_inverse=True)
    p_ids, p_idx = np.unique(pred, return_inverse=True)
    g_idx = g_idx.reshape(h, w) + (0 if g_ids[0] == 0 else 1)
    p_idx = p_idx.reshape(h, w) + (0 if p_ids[0] == 0 else 1)
    n_g = int(np.count_nonzero(g_ids))
    n_p = int(np.count_nonzero(p_ids))
    if n_g == 0 and n_p == 0:
        return SegmentationScores(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, float("nan"), 0, 0, 0)
    if n_p == 0:
        return SegmentationScores(1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, n_g, 0, 0)
    if n_g == 0:
        return SegmentationScores(0.0, 1.0, 0.0, 0.0, 1.0, 0.0, float("nan"), 0, n_p, 0)

    table = np.bincount((g_idx * (n_p + 1) + p_idx).ravel(), minlength=(n_g + 1) * (n_p + 1))
    table = table.reshape(n_g + 1, n_p + 1)
    tp = table[1:, 1:].astype(np.float64)          # n_g x n_p
    g_size = table[1:, :].sum(axis=1).astype(np.float64)
    p_size = table[:, 1:].sum(axis=0).astype(np.float64)
    prec = tp / p_size[None, :]
    rec = tp / g_size[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        F = np.where(prec + rec > 0, 2 * prec * rec / (prec + rec), 0.0)
    rows, cols = linear_sum_assignment(F, maximize=True)

    op = tp[rows, cols].sum() / p_size.sum()
    orr = tp[rows, cols].sum() / g_size.sum()
    n_f75 = int(np.count_nonzero(F[rows, cols] > 0.75))

    # Boundaries, each computed in a window around the object(s) grown by the radius + 1.
    radius = boundary_radius((h, w), bound_th)
    se = disk(radius)
    pad = radius + 2
    g_box = _bboxes(g_idx, n_g, w)
    p_box = _bboxes(p_idx, n_p, w)

    def bmap(idx_img, k, win):
        return seg2bmap(idx_img[win] == k)

    n_bp = sum(int(bmap(p_idx, j + 1, _window([p_box[j]], pad, (h, w))).sum()) for j in range(n_p))
    n_bg = sum(int(bmap(g_idx, i + 1, _window([g_box[i]], pad, (h, w))).sum()) for i in range(n_g))
    prec_tp = rec_tp = 0
    for i, j in zip(rows, cols):
        win = _window([g_box[i], p_box[j]], pad, (h, w))
        bg = bmap(g_idx, i + 1, win)
        bp = bmap(p_idx, j + 1, win)
        prec_tp += int(np.count_nonzero(bp & _dilate(bg, se)))
        rec_tp += int(np.count_nonzero(bg & _dilate(bp, se)))
    bp_ = prec_tp / n_bp if n_bp else 0.0
    br_ = rec_tp / n_bg if n_bg else 0.0
    return SegmentationScores(float(op), float(orr), _f(op, orr), float(bp_), float(br_), _f(bp_, br_),
                              n_f75 / n_g, n_g, n_p, n_f75)


def mean_scores(per_image: Sequence[SegmentationScores]) -> SegmentationScores:
    """Plain mean of per-image scores (share_f75 over images with GT objects); counts are summed."""
    if not per_image:
        raise DataError("segmentation metric: no images to average")
    vals = {k: np.array([getattr(s, k) for s in per_image], dtype=np.float64) for k in KEYS}
    out = {k: float(np.mean(v)) for k, v in vals.items() if k != "share_f75"}
    share = vals["share_f75"]
    out["share_f75"] = float(np.mean(share[~np.isnan(share)])) if np.any(~np.isnan(share)) else float("nan")
    return SegmentationScores(**out, n_gt=sum(s.n_gt for s in per_image), n_pred=sum(s.n_pred for s in per_image),
                              n_f75=sum(s.n_f75 for s in per_image), n_images=len(per_image))


def segmentation_prf(gt: Union[np.ndarray, Iterable[np.ndarray]], pred: Union[np.ndarray, Iterable[np.ndarray]],
                     bound_th: float = 0.003) -> SegmentationScores:
    """Overlap and Boundary P/R/F of instance label images (see the module docstring).

    Args:
        gt, pred: one H x W integer label image each (0 background, objects >= 1; GT < 0 ignored),
            or equally long sequences (or N x H x W arrays) of them.
        bound_th: boundary tolerance, a fraction of the image diagonal (< 1) or pixels (>= 1).
    Returns:
        SegmentationScores for the image, or the mean over the images.
    """
    if isinstance(gt, np.ndarray) and gt.ndim == 2:
        return _image_scores(gt, np.asarray(pred), bound_th)
    gts, preds = list(gt), list(pred)
    if len(gts) != len(preds):
        raise DataError(f"segmentation metric: {len(gts)} GT images but {len(preds)} predictions")
    return mean_scores([_image_scores(g, p, bound_th) for g, p in zip(gts, preds)])
