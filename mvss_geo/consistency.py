"""Label-free multi-view consistency score of a segmenter on an RGB-D sequence.

For a frame pair (r, t) with a relative pose, both views' predicted objects are
associated (`mvss_geo.association.associate`), and every co-visible pixel (a
pixel of one view whose reprojection reaches the other view and passes the
depth check) that lies on a predicted object in at least one of the two views
is counted. It is *consistent* when the object it lies on in r and the one it
lands on in t are an associated pair. The score is consistent / counted over
both directions (r -> t and t -> r) and all pairs of a sequence: 1.0 means every
object pixel seen twice is segmented as the same, associated object; a segmenter
that splits, merges or drops objects differently in the two views scores lower.
Background-on-background pixels are not counted (they would reward predicting
nothing).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional, Sequence

import numpy as np

from mvss_geo.association import IGNORE, Association, associate
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import relative_pose


@dataclass
class PairConsistency:
    """Counts of one frame pair (both directions summed)."""

    index_r: int
    index_t: int
    consistent_px: int
    counted_px: int
    n_matched: int
    n_objects_r: int
    n_objects_t: int

    @property
    def score(self) -> float:
        return self.consistent_px / self.counted_px if self.counted_px else float("nan")


@dataclass
class ConsistencyResult:
    """Score of a sequence: pixel-weighted over all pairs."""

    pairs: list[PairConsistency] = field(default_factory=list)

    @property
    def score(self) -> float:
        c = sum(p.consistent_px for p in self.pairs)
        n = sum(p.counted_px for p in self.pairs)
        return c / n if n else float("nan")

    @property
    def mean_matched(self) -> float:
        return float(np.mean([p.n_matched for p in self.pairs])) if self.pairs else float("nan")

    def as_dict(self) -> dict:
        return {
            "score": self.score,
            "pairs": len(self.pairs),
            "mean_matched_objects": self.mean_matched,
            "per_pair": [
                {"r": p.index_r, "t": p.index_t, "score": p.score, "counted_px": p.counted_px, "matched": p.n_matched}
                for p in self.pairs
            ],
        }


def _consistent_counts(warped: np.ndarray, labels: np.ndarray, pairs_src_dst: np.ndarray) -> tuple[int, int]:
    """(consistent, counted) over pixels reached by the warp where either label is an object."""
    reached = warped != IGNORE
    w, l = warped[reached].astype(np.int64), labels[reached].astype(np.int64)
    on_object = (w > 0) | (l > 0)
    w, l = w[on_object], l[on_object]
    if len(pairs_src_dst) == 0 or len(w) == 0:
        return 0, int(len(w))
    big = int(max(w.max(), l.max(), pairs_src_dst.max())) + 2
    keys = (pairs_src_dst[:, 0] + 1) * big + (pairs_src_dst[:, 1] + 1)
    consistent = np.isin((w + 1) * big + (l + 1), keys)
    return int(consistent.sum()), int(len(w))


def pair_consistency(
    labels_r: np.ndarray, labels_t: np.ndarray, assoc: Association, index_r: int = 0, index_t: int = 0
) -> PairConsistency:
    """Consistency counts of one pair from its predicted labels and their Association."""
    c1, n1 = _consistent_counts(assoc.warped_rt, labels_t, assoc.pairs)
    c2, n2 = _consistent_counts(assoc.warped_tr, labels_r, assoc.pairs[:, ::-1])
    return PairConsistency(index_r, index_t, c1 + c2, n1 + n2, assoc.n_matched, len(assoc.ids_r), len(assoc.ids_t))


def frame_pairs(n_frames: int, gap: int, stride: int = 1) -> list[tuple[int, int]]:
    """(r, r + gap) for r = 0, stride, 2 stride, ... while r + gap < n_frames."""
    return [(r, r + gap) for r in range(0, max(n_frames - gap, 0), max(stride, 1))]


def sequence_consistency(
    sequence: RGBDSequence,
    predict: Callable[[RGBDFrame], np.ndarray],
    T_world_cam: Optional[np.ndarray] = None,
    gap: int = 10,
    stride: int = 1,
    pairs: Optional[Iterable[tuple[int, int]]] = None,
    iou_threshold: float = 0.2,
    progress: Optional[Callable[[Iterable], Iterable]] = None,
) -> ConsistencyResult:
    """Label-free consistency of `predict` (frame -> H x W labels) over frame pairs of a sequence.

    Args:
        T_world_cam: N x 4 x 4 camera-to-world poses (default: the sequence's gt_poses,
            which may come from a tracker); pairs with a non-finite pose are skipped.
        gap, stride: pairs (r, r + gap) every `stride` frames, unless `pairs` is given.
        progress: optional wrapper for the pair iterator (e.g. tqdm).
    """
    poses = sequence.gt_poses if T_world_cam is None else np.asarray(T_world_cam)
    if poses is None:
        from mvss_geo.errors import DataError

        raise DataError(f"{sequence.name or sequence.path}: no poses for the consistency score; pass T_world_cam")
    todo: Sequence[tuple[int, int]] = list(pairs) if pairs is not None else frame_pairs(len(sequence), gap, stride)
    cache: dict[int, tuple[RGBDFrame, np.ndarray]] = {}

    def get(i: int) -> tuple[RGBDFrame, np.ndarray]:
        if i not in cache:
            frame = sequence[i]
            cache[i] = (frame, np.asarray(predict(frame)))
        return cache[i]

    result = ConsistencyResult()
    for r, t in (progress(todo) if progress else todo):
        if not (np.all(np.isfinite(poses[r])) and np.all(np.isfinite(poses[t]))):
            continue
        (fr, lr), (ft, lt) = get(r), get(t)
        assoc = associate(lr, lt, fr.depth_m, ft.depth_m, fr.K, relative_pose(poses[r], poses[t]),
                          iou_threshold=iou_threshold)
        result.pairs.append(pair_consistency(lr, lt, assoc, r, t))
        for k in [k for k in cache if k < r]:  # pairs run in order: drop frames no later pair needs
            del cache[k]
    return result
