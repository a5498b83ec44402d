"""Label-free alternatives and clean-ups of the pseudo-labels: geometric pseudo-labels and the table-plane prior.

`geometric_pseudo_labels` replaces the network's clusters by the purely geometric
segmentation of the view's own depth (RANSAC table plane removed, the rest split
into 3D-connected components, `mvss_geo.geometric_segmenter`); everything else of
MVSS (reprojection, association, losses) is unchanged. Not in the paper: it is the
classical-geometry variant's label-free teacher, measured in docs/adaptation.md.

The pretrained network splits the (textured) table of the target domain into
several clusters; only the largest becomes background, the other table pieces
are treated as objects, are associated across views and reinforced by the
losses (measured: Overlap P falls). With `table_prior`, the dominant plane of
each view's depth is fitted by RANSAC (`mvss_geo.geometric_segmenter`), and a
pseudo-label segment with most of its pixels on (within `plane_dist_m`) or below
the plane becomes background. Geometry only, no labels.
"""
from __future__ import annotations

import numpy as np

from mvss_geo.geometric_segmenter import GeometricSegmenter
from mvss_geo.geometry import backproject


def geometric_pseudo_labels(depth_m: np.ndarray, K: np.ndarray, seed: int = 0,
                            min_points_at_320x240: int = 40) -> np.ndarray:
    """H x W pseudo-labels (0 background, 1..N) of one view at the depth image's own resolution."""
    h, w = depth_m.shape
    min_points = max(5, int(round(min_points_at_320x240 * h * w / (320 * 240))))
    seg = GeometricSegmenter(stride=1, min_points=min_points, seed=seed)
    return seg.segment_small(np.where(np.isfinite(depth_m), depth_m, 0).astype(np.float32),
                             np.asarray(K, dtype=np.float64)).astype(np.int64)


def table_prior(labels: np.ndarray, depth_m: np.ndarray, K: np.ndarray, plane_dist_m: float = 0.012,
                max_share: float = 0.5, seed: int = 0) -> np.ndarray:
    """H x W labels with every segment that lies mostly on/below the dominant plane set to 0."""
    xyz = backproject(depth_m, K)
    valid = depth_m > 0
    plane = GeometricSegmenter(plane_dist_m=plane_dist_m, seed=seed).fit_plane(xyz[valid])
    if plane is None:
        return labels
    on_plane = valid & ((xyz @ plane[:3] + plane[3]) <= plane_dist_m)
    out = labels.copy()
    ids = labels[labels > 0]
    if ids.size == 0:
        return out
    n = int(labels.max()) + 1
    total = np.bincount(labels[labels > 0], minlength=n)
    flat = np.bincount(labels[(labels > 0) & on_plane], minlength=n)
    share = np.where(total > 0, flat / np.maximum(total, 1), 0.0)
    out[(labels > 0) & (share[np.maximum(labels, 0)] > max_share)] = 0
    return out
