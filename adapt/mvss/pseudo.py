"""Geometry of a view for the pseudo-labels: the geometric segmentation of its depth and its table plane.

`geometric_pseudo_labels` is the purely geometric segmentation of a view's own depth (RANSAC table
plane removed, the rest split into 3D-connected components, `mvss_geo.geometric_segmenter`): the
classical-geometry variant's label-free teacher. `plane_height` and `plane_share` give the height of
every pixel above the view's dominant (table) plane and how much of the view that plane covers; the
trainer ignores raised background (objects a teacher missed) and scales the background term with them.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from mvss_geo.geometric_segmenter import GeometricSegmenter, ransac_plane
from mvss_geo.geometry import backproject


def geometric_pseudo_labels(depth_m: np.ndarray, K: np.ndarray, seed: int = 0,
                            min_points_at_320x240: int = 40, **segmenter_options) -> np.ndarray:
    """H x W pseudo-labels of one view at the depth image's own resolution: 0 background, 1..N objects,
    -1 (ignored) where there is no depth and no segment encloses the pixel: without depth, geometry says
    nothing (depth drops out most at object edges, and a pixel taught as background there shrinks the
    network's objects). The segmenter joins the parts of one object (`GeometricSegmenter.join_parts`: a cup
    cut at its rim into its outer and inner wall), which the reference segmenter leaves apart.
    segmenter_options: other `GeometricSegmenter` options (default: its defaults, `join_parts` on)."""
    h, w = depth_m.shape
    min_points = max(5, int(round(min_points_at_320x240 * h * w / (320 * 240))))
    seg = GeometricSegmenter(stride=1, min_points=min_points, seed=seed, **{"join_parts": True, **segmenter_options})
    depth = np.where(np.isfinite(depth_m), depth_m, 0).astype(np.float32)
    # the seeded numpy RANSAC below (Open3D's is not repeatable across calls): the same labels for a seed,
    # so a resumed adaptation repeats the uninterrupted one
    plane = ransac_plane(backproject(depth, K)[depth > 0], seg.plane_dist_m, seed=seed)
    if plane is None:
        return np.where(depth > 0, 0, -1).astype(np.int64)
    labels = seg.segment_small(depth, np.asarray(K, dtype=np.float64), plane=plane).astype(np.int64)
    labels[(labels == 0) & (depth <= 0)] = -1
    return labels


def plane_height(depth_m: np.ndarray, K: np.ndarray, plane_dist_m: float = 0.012,
                 seed: int = 0) -> Optional[np.ndarray]:
    """H x W signed distance of every pixel's point to the view's table plane (the dominant RANSAC plane,
    or the table standing on it where that is the floor: `GeometricSegmenter.table_plane`, as the
    geometric pseudo-labels take it), camera side positive, NaN without depth; None when no plane can be
    fitted. Fit once per view."""
    xyz = backproject(depth_m, K)
    valid = depth_m > 0
    plane = ransac_plane(xyz[valid], plane_dist_m, seed=seed)
    if plane is None:
        return None
    plane = GeometricSegmenter(plane_dist_m=plane_dist_m, seed=seed).table_plane(xyz[valid], plane)
    return np.where(valid, xyz @ plane[:3] + plane[3], np.nan)


def plane_share(height: Optional[np.ndarray], plane_dist_m: float = 0.012) -> float:
    """Share of the valid pixels within plane_dist_m of the view's dominant plane, from
    `plane_height(...)`: how much of the view is table. 0 without a plane or without depth."""
    if height is None:
        return 0.0
    h = height[np.isfinite(height)]
    return float((np.abs(h) <= plane_dist_m).mean()) if len(h) else 0.0
