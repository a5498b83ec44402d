"""Video-wide pseudo-labels: per-frame instance segments fused in a 3D voxel map and rendered back.

1. Lift: each fused frame's labelled pixels (0 background, 1.. segments; -1 ignored) are
   back-projected with their depth and camera-to-world pose and fall into world voxels of
   `voxel_m` (integer coordinates packed into one int64 key).
2. Associate: the current map is looked up at the frame's points (each voxel's leading label),
   an IoU matrix between the frame's segments and the map's instances is counted over the
   pixels the map already covers, and the Hungarian algorithm pairs them (IoU >= `iou_threshold`).
   An unpaired segment lying mostly (`containment`) on one instance joins it (a fragment of a
   split object); any other starts a new instance.
3. Vote: every voxel the frame sees gets one vote per view, shared among the labels of its
   pixels (background included), so a near view does not outweigh a far one.
4. Finish: instances paired in fewer than `min_views` frames are dropped with their votes;
   each voxel takes its leading label if it leads the runner-up by `min_margin` of its votes,
   else it is uncertain; instances are numbered 1..K by decreasing voxel count.
5. Render: a pixel's pseudo-label is the label of the voxel its back-projected point falls in
   (exact where depth exists: the pixel's own surface is the nearest one); no depth, no voxel or
   an uncertain voxel give -1 (ignore). Any (K, width, height) of the same camera can be asked for.

The map is a sorted array of (voxel, label) vote keys with float32 weights: memory grows with
the observed surface, not with the number of frames.
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence, Union

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import scale_intrinsics

log = logging.getLogger(__name__)

IGNORE = -1
_COORD_BITS = 16                       # per voxel coordinate: +-32768 voxels (+-327 m at 1 cm)
_LABEL_BITS = 15                       # labels 0..32767 in a vote key
_COORD_OFFSET = 1 << (_COORD_BITS - 1)
_LABEL_MASK = (1 << _LABEL_BITS) - 1

LabelSource = Union[Sequence[Optional[np.ndarray]], Callable[[int, RGBDFrame], Optional[np.ndarray]]]


@dataclass(frozen=True)
class FusionConfig:
    """Options of the fusion (see the module docstring for where each acts)."""

    voxel_m: float = 0.01          # voxel edge
    iou_threshold: float = 0.2     # Hungarian pairs below it are not paired
    containment: float = 0.5       # an unpaired segment with this share of its pixels on one instance joins it (1: off)
    min_views: int = 3             # instances paired in fewer frames are dropped
    min_margin: float = 0.3        # (leading - runner-up) / all votes of a voxel, else uncertain
    min_votes: float = 1.0         # views' worth of votes a voxel needs to be labelled
    max_depth_m: float = 0.0       # points farther are not fused (0: no limit)

    def __post_init__(self) -> None:
        if not self.voxel_m > 0:
            raise ConfigError(f"label fusion: voxel_m must be > 0, got {self.voxel_m}")
        for name in ("iou_threshold", "containment", "min_margin"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ConfigError(f"label fusion: {name} must be in [0, 1], got {v}")
        if self.min_views < 1:
            raise ConfigError(f"label fusion: min_views must be >= 1, got {self.min_views}")
        if self.min_votes < 0 or self.max_depth_m < 0:
            raise ConfigError("label fusion: min_votes and max_depth_m must be >= 0")

    @classmethod
    def from_dict(cls, d: dict) -> "FusionConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"label fusion: unknown option(s) {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameFusion:
    """What one frame contributed.

    Attributes:
        index: position of the frame in the sequence.
        fused: False when the frame was skipped (`reason` says why).
        segment_ids: the frame's segment ids (>= 1) that had depth.
        instance_ids: the map instance (raw id, before `FusedLabels.raw_to_final`) each one joined.
        paired / joined / new: segments paired by the Hungarian step, joined by containment, started.
        points: labelled pixels with depth that voted.
    """

    index: int
    fused: bool = True
    reason: str = ""
    segment_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    instance_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    paired: int = 0
    joined: int = 0
    new: int = 0
    points: int = 0


# ------------------------------------------------------------------ voxel keys
def voxel_keys(points_world: np.ndarray, voxel_m: float, where: str = "points") -> np.ndarray:
    """M x 3 world points -> M int64 keys of their voxels (coordinates packed in 16 bits each)."""
    v = np.floor(np.asarray(points_world, dtype=np.float64) / voxel_m).astype(np.int64) + _COORD_OFFSET
    if v.size and (v.min() < 0 or v.max() >= (1 << _COORD_BITS)):
        raise DataError(f"{where}: points beyond +-{_COORD_OFFSET * voxel_m:.0f} m of the world origin "
                        f"(voxel {voxel_m} m): poses or depth are not in metres")
    return (v[:, 0] << (2 * _COORD_BITS)) | (v[:, 1] << _COORD_BITS) | v[:, 2]


def voxel_centres(keys: np.ndarray, voxel_m: float) -> np.ndarray:
    """M int64 voxel keys -> M x 3 float64 voxel centres in the world frame."""
    mask = (1 << _COORD_BITS) - 1
    ijk = np.stack([(keys >> (2 * _COORD_BITS)) & mask, (keys >> _COORD_BITS) & mask, keys & mask], axis=1)
    return (ijk - _COORD_OFFSET + 0.5) * voxel_m


def resample_depth(depth_m: np.ndarray, K_depth: np.ndarray, K_out: np.ndarray, shape_out: tuple[int, int]) -> np.ndarray:
    """Depth of the same camera seen through K_out at shape_out (H, W): nearest sample along each pixel's ray.

    The camera centre is shared, so the depth (z) of a ray is the same in both images; only the
    pixel grid changes. Pixels whose ray leaves the depth image get 0 (invalid).
    """
    h, w = shape_out
    hd, wd = depth_m.shape
    u = (np.arange(w) - K_out[0, 2]) / K_out[0, 0] * K_depth[0, 0] + K_depth[0, 2]
    v = (np.arange(h) - K_out[1, 2]) / K_out[1, 1] * K_depth[1, 1] + K_depth[1, 2]
    ui = np.floor(u + 0.5).astype(np.int64)
    vi = np.floor(v + 0.5).astype(np.int64)
    ok_u, ok_v = (ui >= 0) & (ui < wd), (vi >= 0) & (vi < hd)
    out = depth_m[np.clip(vi, 0, hd - 1)[:, None], np.clip(ui, 0, wd - 1)[None, :]].astype(np.float32)
    out[~(ok_v[:, None] & ok_u[None, :])] = 0
    return out


def _pixel_points(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """World points (float32, M x 3) of the pixels in `mask` (row-major order)."""
    f32 = np.float32
    vv, uu = np.nonzero(mask)
    z = depth_m[vv, uu].astype(f32)
    a = ((np.arange(mask.shape[1], dtype=f32) - f32(K[0, 2])) / f32(K[0, 0]))[uu]  # x / z
    b = ((np.arange(mask.shape[0], dtype=f32) - f32(K[1, 2])) / f32(K[1, 1]))[vv]  # y / z
    R = T_world_cam[:3, :3].astype(f32)
    t = T_world_cam[:3, 3].astype(f32)
    out = np.empty((len(z), 3), dtype=f32)
    for k in range(3):
        out[:, k] = (R[k, 0] * a + R[k, 1] * b + R[k, 2]) * z + t[k]
    return out


def _usable_depth(depth_m: np.ndarray, max_depth_m: float) -> np.ndarray:
    d = np.asarray(depth_m)
    ok = np.isfinite(d) & (d > 0)
    if max_depth_m > 0:
        ok &= d <= max_depth_m
    return ok


# ------------------------------------------------------------------ votes
class VoxelVotes:
    """Sorted sparse vote table: key = voxel key << 15 | label, weight = views' worth of votes."""

    def __init__(self) -> None:
        self.keys = np.zeros(0, dtype=np.int64)
        self.weights = np.zeros(0, dtype=np.float32)

    def __len__(self) -> int:
        return len(self.keys)

    def add(self, keys: np.ndarray, weights: np.ndarray) -> None:
        """Add votes (`keys` sorted and unique)."""
        pos = np.searchsorted(self.keys, keys)
        hit = pos < len(self.keys)
        hit[hit] = self.keys[pos[hit]] == keys[hit]
        self.weights[pos[hit]] += weights[hit]  # unique keys: no repeated index
        miss = ~hit
        if miss.any():
            self.keys = np.insert(self.keys, pos[miss], keys[miss])
            self.weights = np.insert(self.weights, pos[miss], weights[miss].astype(np.float32))

    def shares(self, voxels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vote shares of the (sorted, unique) `voxels`: (voxel position, label, share of the voxel's votes)
        per table entry, in voxel order; voxels without votes have no entry."""
        lo = np.searchsorted(self.keys, voxels << _LABEL_BITS)
        hi = np.searchsorted(self.keys, (voxels + 1) << _LABEL_BITS)
        n = hi - lo
        group = np.repeat(np.arange(len(voxels)), n)
        pos = lo[group] + np.arange(int(n.sum())) - (np.cumsum(n) - n)[group]
        w = self.weights[pos].astype(np.float64)
        total = np.bincount(group, weights=w, minlength=len(voxels))
        return group, self.keys[pos] & _LABEL_MASK, w / total[group]


# ------------------------------------------------------------------ result
@dataclass
class FusedLabels:
    """The fused 3D instances: a voxel map with one label per voxel.

    Attributes:
        voxel_m: voxel edge in metres.
        voxel_keys: M int64 sorted voxel keys (`voxel_centres` gives their centres).
        voxel_labels: M int32: 0 background, 1..K instance, -1 uncertain (low margin or few votes).
        voxel_margin: M float32 (leading - runner-up) / all votes.
        instance_views: K + 1 int, frames in which each instance was paired (index 0 unused).
        instance_voxels: K + 1 int, voxels each instance labels (index 0: background voxels).
        raw_to_final: dict raw instance id (as in FrameFusion.instance_ids) -> final id (dropped: absent).
        frames: one FrameFusion per input frame.
        dropped: raw ids of instances dropped by min_views.
        seconds: timings by stage.
        reason: "" or why the map has no instance (then `empty` is True).
    """

    voxel_m: float
    voxel_keys: np.ndarray
    voxel_labels: np.ndarray
    voxel_margin: np.ndarray
    instance_views: np.ndarray
    instance_voxels: np.ndarray
    raw_to_final: dict
    frames: list
    dropped: list
    config: FusionConfig
    seconds: dict = field(default_factory=dict)
    reason: str = ""

    @property
    def n_instances(self) -> int:
        return int(len(self.instance_views) - 1)

    @property
    def empty(self) -> bool:
        """True when no instance survived (every pixel renders as background or ignore)."""
        return self.n_instances == 0

    def lookup(self, points_world: np.ndarray) -> np.ndarray:
        """M x 3 world points -> M int32 labels of their voxels (-1: no voxel or uncertain)."""
        out = np.full(len(points_world), IGNORE, dtype=np.int32)
        if len(self.voxel_keys) == 0 or len(points_world) == 0:
            return out
        keys = voxel_keys(points_world, self.voxel_m)
        pos = np.clip(np.searchsorted(self.voxel_keys, keys), 0, len(self.voxel_keys) - 1)
        hit = self.voxel_keys[pos] == keys
        out[hit] = self.voxel_labels[pos[hit]]
        return out

    def render(self, depth_m: np.ndarray, K_depth: np.ndarray, T_world_cam: np.ndarray,
               K: Optional[np.ndarray] = None, size: Optional[tuple[int, int]] = None) -> np.ndarray:
        """Pseudo-labels of one view: H x W int32 (0 background, 1..K instance, -1 ignore).

        Args:
            depth_m: the view's depth (metres, 0 invalid) with its intrinsics K_depth.
            T_world_cam: 4 x 4 camera-to-world pose of the view.
            K, size: intrinsics and (width, height) to render at; default the depth image's own.
                Only `size`: K_depth scaled to it (`scale_intrinsics`).
        """
        K_depth = np.asarray(K_depth, dtype=np.float64)
        hd, wd = depth_m.shape
        w, h = (wd, hd) if size is None else (int(size[0]), int(size[1]))
        if K is None:
            K = K_depth if (w, h) == (wd, hd) else scale_intrinsics(K_depth, w / wd, h / hd)
        K = np.asarray(K, dtype=np.float64)
        depth = depth_m if ((w, h) == (wd, hd) and np.array_equal(K, K_depth)) else resample_depth(depth_m, K_depth, K, (h, w))
        out = np.full((h, w), IGNORE, dtype=np.int32)
        T = np.asarray(T_world_cam, dtype=np.float64)
        if not np.all(np.isfinite(T)):
            return out
        ok = _usable_depth(depth, self.config.max_depth_m)
        out[ok] = self.lookup(_pixel_points(depth, K, T, ok))
        return out

    def summary(self) -> dict:
        """JSON-ready counts (instances, views and voxels per instance, per-frame association)."""
        return {
            "instances": self.n_instances, "empty": self.empty, "reason": self.reason,
            "voxel_m": self.voxel_m, "voxels": int(len(self.voxel_keys)),
            "voxels_uncertain": int(np.count_nonzero(self.voxel_labels == IGNORE)),
            "voxels_background": int(self.instance_voxels[0]) if len(self.instance_voxels) else 0,
            "instance_views": {str(k): int(v) for k, v in enumerate(self.instance_views) if k},
            "instance_voxels": {str(k): int(v) for k, v in enumerate(self.instance_voxels) if k},
            "dropped_instances": len(self.dropped),
            "frames_fused": sum(f.fused for f in self.frames),
            "frames_skipped": {str(f.index): f.reason for f in self.frames if not f.fused},
            "config": self.config.to_dict(), "seconds": {k: round(v, 4) for k, v in self.seconds.items()},
        }


# ------------------------------------------------------------------ fusion
class LabelFusion:
    """Incremental fusion: `add(...)` per frame, then `result()`."""

    def __init__(self, config: Optional[FusionConfig] = None) -> None:
        self.config = config or FusionConfig()
        self.votes = VoxelVotes()
        self.views: list[int] = [0]          # raw instance id -> frames paired (id 0 = background, unused)
        self.frames: list[FrameFusion] = []

    def add(self, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, labels: np.ndarray,
            index: Optional[int] = None, name: str = "") -> FrameFusion:
        """Fuse one frame's labels (H_l x W_l int; 0 background, >= 1 segments, -1 ignore).

        Labels at another size than the depth are lifted through K scaled to their size
        (the depth sampled at the nearest pixel along each label pixel's ray).
        """
        cfg = self.config
        where = name or f"frame {len(self.frames)}"
        index = len(self.frames) if index is None else int(index)
        labels = np.asarray(labels)
        if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
            raise DataError(f"{where}: labels must be an H x W integer image, got {labels.shape} {labels.dtype}")
        if labels.size and labels.min() < IGNORE:
            raise DataError(f"{where}: labels below -1 ({int(labels.min())}); expected 0 background, >= 1 segments, -1 ignore")
        if labels.size and labels.max() > _LABEL_MASK:
            raise DataError(f"{where}: segment id {int(labels.max())} above {_LABEL_MASK}")
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4):
            raise DataError(f"{where}: pose must be 4 x 4, got {T.shape}")
        if not np.all(np.isfinite(T)):
            return self._skip(index, "pose not finite")
        K = np.asarray(K, dtype=np.float64)
        depth = np.asarray(depth_m)
        if labels.shape != depth.shape:
            hl, wl = labels.shape
            K_l = scale_intrinsics(K, wl / depth.shape[1], hl / depth.shape[0])
            depth, K = resample_depth(depth, K, K_l, labels.shape), K_l
        ok = _usable_depth(depth, cfg.max_depth_m) & (labels >= 0)
        if not ok.any():
            return self._skip(index, "no labelled pixel with depth")
        keys = voxel_keys(_pixel_points(depth, K, T, ok), cfg.voxel_m, where)
        # One sort: pixels per (voxel, frame label) entry, in voxel order.
        entry, count = np.unique((keys << _LABEL_BITS) | labels[ok].astype(np.int64), return_counts=True)
        e_vox, e_lab = entry >> _LABEL_BITS, entry & _LABEL_MASK
        start = np.flatnonzero(np.r_[True, e_vox[1:] != e_vox[:-1]])
        vox = e_vox[start]
        e_group = np.repeat(np.arange(len(vox)), np.diff(np.r_[start, len(e_vox)]))
        seg_ids = np.unique(e_lab[e_lab >= 1])

        # Associate the frame's segments with the map's instances, on the voxels the map covers.
        assign, paired, joined = self._associate(e_group, e_lab, count, len(vox), self.votes.shares(vox), seg_ids)
        new = np.flatnonzero(assign < 0)
        if len(self.views) - 1 + len(new) > _LABEL_MASK:
            raise DataError(f"{where}: more than {_LABEL_MASK} instances started")
        assign[new] = np.arange(len(self.views), len(self.views) + len(new))
        self.views.extend([0] * len(new))
        for inst in np.unique(assign):
            self.views[int(inst)] += 1

        # Vote: one vote per view and voxel, shared among the labels of its pixels.
        lut = np.zeros(int(e_lab.max()) + 1, dtype=np.int64)
        lut[seg_ids] = assign
        per_voxel = np.bincount(e_group, weights=count, minlength=len(vox))
        w = count / per_voxel[e_group]
        vote = (e_vox << _LABEL_BITS) | lut[e_lab]
        if joined:  # several segments of one instance in a voxel: one entry
            vote, where_ = np.unique(vote, return_inverse=True)
            w = np.bincount(where_, weights=w)
        self.votes.add(vote, w.astype(np.float32))
        rec = FrameFusion(index, True, "", seg_ids, assign.copy(), paired, joined, len(new), int(count.sum()))
        self.frames.append(rec)
        return rec

    def _associate(self, e_group: np.ndarray, e_lab: np.ndarray, e_count: np.ndarray, n_vox: int, shares: tuple,
                   seg_ids: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Raw instance id per segment (-1: start a new one), and how many were paired / joined.

        The frame enters as (voxel, frame label, pixels) entries. Counts are soft: a pixel adds to
        instance j the share of j's votes in its voxel, so an instance that is still a minority
        somewhere (a merge seen early, outvoted later) keeps its evidence instead of losing every
        tie to the leading label.
        """
        assign = np.full(len(seg_ids), -1, dtype=np.int64)
        n = len(self.views) - 1                                   # instances 1..n -> columns 0..n-1
        group, label, share = shares
        if len(seg_ids) == 0 or n == 0 or len(group) == 0:
            return assign, 0, 0
        m = len(seg_ids)
        row = np.where(e_lab >= 1, np.searchsorted(seg_ids, e_lab), m)  # row m: background pixels
        # each frame entry meets each vote entry of its voxel
        n_votes = np.bincount(group, minlength=n_vox)
        first = np.cumsum(n_votes) - n_votes
        rep = n_votes[e_group]
        pair = np.repeat(np.arange(len(e_group)), rep)
        vote = first[e_group][pair] + np.arange(int(rep.sum())) - (np.cumsum(rep) - rep)[pair]
        obj = label[vote] >= 1
        pair, vote = pair[obj], vote[obj]
        inter = np.bincount(row[pair] * n + (label[vote] - 1), weights=e_count[pair] * share[vote],
                            minlength=(m + 1) * n).reshape(m + 1, n)
        area_j = inter.sum(axis=0)                                 # soft pixels of j, background rows included
        inter = inter[:m]
        covered = rep > 0
        area_s_cov = np.bincount(row[covered], weights=e_count[covered], minlength=m + 1)[:m]
        area_s = np.bincount(row, weights=e_count, minlength=m + 1)[:m]
        union = area_s_cov[:, None] + area_j[None, :] - inter
        with np.errstate(divide="ignore", invalid="ignore"):
            iou = np.where(union > 0, inter / union, 0.0)
        r, c = linear_sum_assignment(iou, maximize=True)
        good = iou[r, c] >= self.config.iou_threshold
        assign[r[good]] = c[good] + 1
        joined = 0
        free = np.flatnonzero(assign < 0)
        if len(free) and self.config.containment < 1:
            # Fragments: an unpaired segment lying mostly on one instance joins it.
            best = inter[free].argmax(axis=1)
            join = inter[free, best] / np.maximum(area_s[free], 1) >= self.config.containment
            assign[free[join]] = best[join] + 1
            joined = int(join.sum())
        return assign, int(good.sum()), joined

    def _skip(self, index: int, reason: str) -> FrameFusion:
        rec = FrameFusion(index, False, reason)
        self.frames.append(rec)
        return rec

    def result(self) -> FusedLabels:
        """Drop instances seen in fewer than min_views frames, label every voxel, number the instances."""
        cfg = self.config
        views = np.asarray(self.views, dtype=np.int64)
        keys, w = self.votes.keys, self.votes.weights
        lab = keys & _LABEL_MASK
        dropped = [int(i) for i in np.flatnonzero(views < cfg.min_views) if i >= 1]
        keep = views[lab] >= cfg.min_views
        keep |= lab == 0
        keys, w, lab = keys[keep], w[keep], lab[keep]
        vox_all = keys >> _LABEL_BITS
        vox, start, n = np.unique(vox_all, return_index=True, return_counts=True)
        group = np.repeat(np.arange(len(vox)), n)
        total = np.bincount(group, weights=w, minlength=len(vox)) if len(vox) else np.zeros(0)
        order = np.lexsort((-lab, w, group))            # per voxel ascending weight: last = leading
        last = order[np.cumsum(n) - 1] if len(vox) else np.zeros(0, np.int64)
        top_w = w[last].astype(np.float64)
        top_lab = lab[last]
        second = np.zeros(len(vox))
        has2 = n >= 2
        second[has2] = w[order[np.cumsum(n) - 2][has2]]
        with np.errstate(divide="ignore", invalid="ignore"):
            margin = np.where(total > 0, (top_w - second) / total, 0.0).astype(np.float32)
        certain = (margin >= cfg.min_margin) & (total >= cfg.min_votes)
        raw = np.where(certain, top_lab, IGNORE)

        # Number the surviving instances 1..K by decreasing voxel count (ties: raw id).
        ids, cnt = np.unique(raw[raw >= 1], return_counts=True)
        rank = np.lexsort((ids, -cnt))
        raw_to_final = {int(ids[r]): k + 1 for k, r in enumerate(rank)}
        lut = np.full(len(views), IGNORE, dtype=np.int32)
        lut[0] = 0
        for r, f in raw_to_final.items():
            lut[r] = f
        final = np.where(raw >= 0, lut[np.maximum(raw, 0)], IGNORE).astype(np.int32)
        k = len(raw_to_final)
        inst_views = np.zeros(k + 1, dtype=np.int64)
        for r, f in raw_to_final.items():
            inst_views[f] = views[r]
        inst_voxels = np.bincount(final[final >= 0], minlength=k + 1)
        reason = ""
        if not any(f.fused for f in self.frames):
            reason = "no frame was fused (no valid pose, or no labelled pixel with depth)"
        elif k == 0:
            reason = (f"no instance was seen in {cfg.min_views} or more views"
                      if len(views) > 1 else "the frames have no segment (background only)")
        if reason:
            log.warning("label fusion: empty map: %s", reason)
        return FusedLabels(cfg.voxel_m, vox, final, margin, inst_views, inst_voxels, raw_to_final,
                           list(self.frames), dropped, cfg, reason=reason)



# ------------------------------------------------------------------ whole sequences

def fuse_labels(frames: Sequence[RGBDFrame], T_world_cam: np.ndarray, labels: LabelSource,
                valid: Optional[np.ndarray] = None, config: Optional[FusionConfig] = None,
                progress: Optional[Callable[[Iterable], Iterable]] = None) -> FusedLabels:
    """Fuse the per-frame instance labels of a sequence into 3D instances.

    Args:
        frames: an RGBDSequence or a list of RGBDFrame (depth in metres, K); loaded one at a time.
        T_world_cam: N x 4 x 4 camera-to-world poses (e.g. a pose source's `Trajectory.T_world_cam`).
        labels: per frame an H_l x W_l int label image (0 background, >= 1 segments, -1 ignore;
            any size of the same camera) or None (not fused); or a callable (index, frame) -> labels.
        valid: N bool; frames flagged False (e.g. `Trajectory.valid`) are not fused. Default: all
            frames with a finite pose.
        config: FusionConfig (defaults: see docs/label-fusion.md).
        progress: optional wrapper of the frame iterator (e.g. tqdm).
    Returns:
        FusedLabels; `.empty` (with `.reason`) when no instance survived.
    """
    n = len(frames)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (n, 4, 4):
        raise DataError(f"label fusion: {n} frames but poses of shape {T.shape} (expected {n} x 4 x 4)")
    valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != (n,):
        raise DataError(f"label fusion: {n} frames but {valid.shape} validity flags")
    if not callable(labels) and len(labels) != n:
        raise DataError(f"label fusion: {n} frames but {len(labels)} label images")
    fusion = LabelFusion(config)
    t0 = time.perf_counter()
    steps: Iterable[int] = range(n)
    for i in (progress(steps) if progress else steps):
        if not valid[i]:
            fusion._skip(i, "pose flagged invalid")
            continue
        frame = frames[i]
        lab = labels(i, frame) if callable(labels) else labels[i]
        if lab is None:
            fusion._skip(i, "no labels")
            continue
        fusion.add(frame.depth_m, frame.K, T[i], lab, index=i, name=frame.name or f"frame {i}")
    t1 = time.perf_counter()
    result = fusion.result()
    result.seconds = {"lift_associate_vote": t1 - t0, "finish": time.perf_counter() - t1}
    return result


def render_labels(fused: FusedLabels, frames: Sequence[RGBDFrame], T_world_cam: np.ndarray,
                  valid: Optional[np.ndarray] = None, K: Optional[np.ndarray] = None,
                  size: Optional[tuple[int, int]] = None) -> list[np.ndarray]:
    """Pseudo-labels of every frame (H x W int32, -1 ignore; all -1 for frames flagged invalid).

    K / size: render at these intrinsics and (width, height), e.g. the network input size
    (see `FusedLabels.render`).
    """
    out = []
    for i in range(len(frames)):
        frame = frames[i]
        if valid is not None and not valid[i]:
            w, h = (frame.width, frame.height) if size is None else size
            out.append(np.full((h, w), IGNORE, dtype=np.int32))
            continue
        out.append(fused.render(frame.depth_m, frame.K, T_world_cam[i], K, size))
    return out


def instance_colours(n: int) -> np.ndarray:
    """(n + 1) x 3 uint8 colours of background (grey) and instances 1..n (those of the overlays)."""
    from mvss_geo.seg_eval import label_palette

    pal = label_palette(n).copy()
    pal[0] = 128
    return pal


def write_ply(path: Union[str, Path], points: np.ndarray, colours: np.ndarray) -> Path:
    """Binary little-endian PLY of M x 3 points with M x 3 uint8 colours, written atomically."""
    from mvss_geo.io_utils import atomic_write_bytes

    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    colours = np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    rec = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                       ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = points.T
    rec["red"], rec["green"], rec["blue"] = colours.T
    header = (f"ply\nformat binary_little_endian 1.0\ncomment mvss fused instances\nelement vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    return atomic_write_bytes(path, header.encode("ascii") + rec.tobytes())


def write_instances_ply(path: Union[str, Path], fused: FusedLabels, background: bool = False) -> Path:
    """Coloured voxel centres of the fused instances (and the background voxels in grey if asked)."""
    keep = fused.voxel_labels >= (0 if background else 1)
    pal = instance_colours(fused.n_instances)
    return write_ply(path, voxel_centres(fused.voxel_keys[keep], fused.voxel_m), pal[fused.voxel_labels[keep]])
