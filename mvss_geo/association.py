"""Cross-frame object association (paper section III-C), without torch.

The predicted object masks of a reference view r and a target view t are
reprojected into the other view with depth and the relative pose (paper eq. 3,
`mvss_geo.geometry.reproject` with its z-buffer and depth check), an IoU matrix
between the objects of both views is built from contingency tables
(`np.bincount`), and the Hungarian algorithm pairs them; pairs whose IoU is
below `iou_threshold` (lambda = 0.2) are false matches.

Paper vs published code (REFERENCE.md section 3): the paper computes the IoU in
both directions (r warped into t, and t warped into r); the published code
computes one (r into t). Both are implemented (`direction`); the default is the
paper's: "both", the mean of the two IoU matrices. The published code also
counts IoU over whole masks; here the counts are restricted to the co-visible
pixels (those a reprojected pixel reached), so an object that is half outside
the other view, or hidden there, is not penalised for the part that cannot be
seen (`covisible_only=False` gives the whole-mask count).

The result relabels both views consistently: matched pair k gets label k in
both views, background stays 0 and everything to be left out of the losses is
-1 (ignore): unmatched objects, the pixels that unmatched objects of the other
view project onto, and an image border band (as the published code).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvss_geo.errors import DataError
from mvss_geo.geometry import reproject, se3_inv, warp_labels

IGNORE = -1
DIRECTIONS = ("both", "rt", "tr", "min")


@dataclass
class Association:
    """Outcome of associating the objects of views r and t.

    Attributes:
        pairs: K x 2 int, (object id in r, object id in t) of each accepted match,
            in the ids of the input label images.
        pair_iou: K float, the (combined) IoU of each accepted pair.
        ids_r, ids_t: M and N object ids (>= 1) present in each view.
        iou_rt: M x N IoU of r's objects warped into t against t's objects (counted in t).
        iou_tr: M x N IoU of t's objects warped into r against r's objects (counted in r).
        iou: M x N the matrix the assignment used.
        labels_r, labels_t: H x W int32 pseudo-labels for the losses: 0 background,
            k = 1..K the k-th matched pair (same k in both views), -1 ignore.
        ignore_r, ignore_t: H x W bool, the -1 pixels of labels_r / labels_t.
        covisible_r, covisible_t: H x W bool, pixels seen by the other view (warp reached them).
        warped_rt: H x W r's input labels splatted into t (-1 where nothing landed).
        warped_tr: H x W t's input labels splatted into r.
        rejected: (id_r, id_t, iou) of Hungarian pairs rejected by the threshold.
    """

    pairs: np.ndarray
    pair_iou: np.ndarray
    ids_r: np.ndarray
    ids_t: np.ndarray
    iou_rt: np.ndarray
    iou_tr: np.ndarray
    iou: np.ndarray
    labels_r: np.ndarray
    labels_t: np.ndarray
    ignore_r: np.ndarray
    ignore_t: np.ndarray
    covisible_r: np.ndarray
    covisible_t: np.ndarray
    warped_rt: np.ndarray
    warped_tr: np.ndarray
    rejected: list[tuple[int, int, float]] = field(default_factory=list)

    @property
    def n_matched(self) -> int:
        return int(len(self.pairs))

    @property
    def n_unmatched(self) -> int:
        """Objects of both views left without a partner (ignored in the losses)."""
        return int(len(self.ids_r) + len(self.ids_t) - 2 * len(self.pairs))


def contingency(a: np.ndarray, b: np.ndarray, ids_a: np.ndarray, ids_b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """len(ids_a) x len(ids_b) pixel counts of (a == ids_a[i]) & (b == ids_b[j]) & mask, by one bincount."""
    ia = _index_of(a[mask], ids_a)
    ib = _index_of(b[mask], ids_b)
    keep = (ia >= 0) & (ib >= 0)
    m, n = len(ids_a), len(ids_b)
    return np.bincount(ia[keep] * n + ib[keep], minlength=m * n).reshape(m, n)


def _index_of(values: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Position of each value in the sorted array `ids`, -1 where absent."""
    if len(ids) == 0:
        return np.full(values.shape, -1, dtype=np.int64)
    pos = np.clip(np.searchsorted(ids, values), 0, len(ids) - 1)
    return np.where(ids[pos] == values, pos, -1)


def iou_matrix(
    warped: np.ndarray, labels: np.ndarray, ids_warped: np.ndarray, ids_labels: np.ndarray, covisible_only: bool = True
) -> np.ndarray:
    """IoU between every object of a warped label image and every object of a label image of the same view.

    Args:
        warped: H x W labels splatted from the other view (-1 where nothing landed).
        labels: H x W labels predicted in this view.
        ids_warped, ids_labels: sorted object ids (>= 1) of each image.
        covisible_only: count only pixels the warp reached (else whole masks).
    Returns:
        len(ids_warped) x len(ids_labels) float64 IoU.
    """
    reached = warped != IGNORE
    region = reached if covisible_only else np.ones_like(reached)
    inter = contingency(warped, labels, ids_warped, ids_labels, reached).astype(np.float64)
    area_w = _areas(warped, ids_warped, region)
    area_l = _areas(labels, ids_labels, region)
    union = area_w[:, None] + area_l[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _areas(labels: np.ndarray, ids: np.ndarray, mask: np.ndarray) -> np.ndarray:
    idx = _index_of(labels[mask], ids)
    return np.bincount(idx[idx >= 0], minlength=len(ids)).astype(np.float64)


def object_ids(labels: np.ndarray) -> np.ndarray:
    """Sorted ids of the objects (>= 1) in a label image."""
    u = np.unique(labels)
    return u[u >= 1]


def border_mask(shape: tuple[int, int], border_px: int) -> np.ndarray:
    """H x W bool, True in a band of `border_px` pixels along the image edges."""
    m = np.zeros(shape, dtype=bool)
    if border_px > 0:
        m[:border_px] = m[-border_px:] = True
        m[:, :border_px] = m[:, -border_px:] = True
    return m


def default_border_px(width: int) -> int:
    """8 pixels at 640 columns, scaled with the image width (at least 1)."""
    return max(1, int(round(8 * width / 640)))


def associate(
    labels_r: np.ndarray,
    labels_t: np.ndarray,
    depth_r: np.ndarray,
    depth_t: np.ndarray,
    K: np.ndarray,
    T_t_r: np.ndarray,
    T_r_t: Optional[np.ndarray] = None,
    iou_threshold: float = 0.2,
    direction: str = "both",
    covisible_only: bool = True,
    border_px: Optional[int] = None,
    occlusion: bool = True,
) -> Association:
    """Associate the predicted objects of views r and t (paper section III-C).

    Args:
        labels_r, labels_t: H x W int predicted labels (0 background, >= 1 objects, -1 ignore).
        depth_r, depth_t: H x W float depth in metres (0 invalid).
        K: 3 x 3 intrinsics shared by both views.
        T_t_r: 4 x 4 pose mapping points of camera r into camera t.
        T_r_t: the backward pose; default inv(T_t_r) (pass a separately estimated
            backward pose to use the paper's two estimates).
        iou_threshold: lambda; Hungarian pairs with IoU below it are rejected.
        direction: "both" (mean of the two IoU matrices, the paper, default),
            "rt" (r warped into t, the published code), "tr", or "min" (the smaller of the two).
        covisible_only: count IoU only over co-visible pixels (see the module docstring).
        border_px: width of the ignored image border; default 8 px at 640 columns.
        occlusion: test the warp against the other view's depth (False: z-buffer only).
    Returns:
        An Association (matched pairs, IoU matrices, relabelled views with ignore masks).
    """
    if direction not in DIRECTIONS:
        raise DataError(f"association: direction must be one of {DIRECTIONS}, got {direction!r}")
    labels_r = np.asarray(labels_r)
    labels_t = np.asarray(labels_t)
    shape = labels_r.shape
    for name, arr in (("labels_t", labels_t), ("depth_r", depth_r), ("depth_t", depth_t)):
        if arr.shape != shape:
            raise DataError(f"association: {name} has shape {arr.shape}, labels_r has {shape}")
    if T_r_t is None:
        T_r_t = se3_inv(T_t_r)

    # 1. Reproject each view's labels into the other (z-buffer + depth agreement).
    rep_rt = reproject(depth_r, K, T_t_r, K, shape, depth_t if occlusion else None)
    rep_tr = reproject(depth_t, K, T_r_t, K, shape, depth_r if occlusion else None)
    warped_rt = warp_labels(labels_r, rep_rt, shape)  # r's labels seen in t
    warped_tr = warp_labels(labels_t, rep_tr, shape)  # t's labels seen in r

    # 2. IoU matrices, both directions, rows = r's objects, columns = t's objects.
    ids_r, ids_t = object_ids(labels_r), object_ids(labels_t)
    iou_rt = iou_matrix(warped_rt, labels_t, ids_r, ids_t, covisible_only)
    iou_tr = iou_matrix(warped_tr, labels_r, ids_t, ids_r, covisible_only).T
    iou = {"both": 0.5 * (iou_rt + iou_tr), "rt": iou_rt, "tr": iou_tr, "min": np.minimum(iou_rt, iou_tr)}[direction]

    # 3. Hungarian on the object x object IoU (background excluded), then the lambda threshold.
    pairs, pair_iou, rejected = [], [], []
    if iou.size:
        rows, cols = linear_sum_assignment(iou, maximize=True)
        for i, j in zip(rows, cols):
            if iou[i, j] >= iou_threshold:
                pairs.append((ids_r[i], ids_t[j]))
                pair_iou.append(iou[i, j])
            else:
                rejected.append((int(ids_r[i]), int(ids_t[j]), float(iou[i, j])))
    pairs_arr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    # 4. Pseudo-labels: matched pair k -> k in both views, background 0, the rest ignored.
    bp = default_border_px(shape[1]) if border_px is None else int(border_px)
    new_r = _relabel(labels_r, pairs_arr[:, 0], ids_r, warped_tr, pairs_arr[:, 1], ids_t, bp)
    new_t = _relabel(labels_t, pairs_arr[:, 1], ids_t, warped_rt, pairs_arr[:, 0], ids_r, bp)
    return Association(
        pairs=pairs_arr, pair_iou=np.asarray(pair_iou, dtype=np.float64), ids_r=ids_r, ids_t=ids_t,
        iou_rt=iou_rt, iou_tr=iou_tr, iou=iou, labels_r=new_r, labels_t=new_t,
        ignore_r=new_r == IGNORE, ignore_t=new_t == IGNORE,
        covisible_r=warped_tr != IGNORE, covisible_t=warped_rt != IGNORE,
        warped_rt=warped_rt, warped_tr=warped_tr, rejected=rejected,
    )


def _relabel(
    labels: np.ndarray, matched: np.ndarray, ids: np.ndarray,
    warped_other: np.ndarray, matched_other: np.ndarray, ids_other: np.ndarray, border_px: int,
) -> np.ndarray:
    """Pseudo-labels of one view: pair index + 1 for matched objects, 0 background, -1 ignore."""
    lut = np.full(len(ids) + 1, IGNORE, dtype=np.int32)  # unmatched objects -> ignore (one spare slot)
    lut[_index_of(matched, ids)] = np.arange(1, len(matched) + 1, dtype=np.int32)
    idx = _index_of(labels, ids)
    out = np.where(idx >= 0, lut[np.maximum(idx, 0)], np.where(labels == 0, 0, IGNORE)).astype(np.int32)
    # Pixels onto which an unmatched object of the other view projects.
    unmatched_other = np.setdiff1d(ids_other, matched_other)
    if len(unmatched_other):
        out[np.isin(warped_other, unmatched_other)] = IGNORE
    out[border_mask(labels.shape, border_px)] = IGNORE
    return out
