"""Purely geometric tabletop segmentation (no learning, no torch): the reference a robotics user would pick.

0. Depth on a quantisation lattice (Kinect v1 at range: terraces a centimetre apart) is smoothed
   first (`mvss_geo.depth_quantisation`); other depth is used as it is.
1. Back-project the depth (every `stride`-th pixel) and fit the dominant plane by
   RANSAC (Open3D `segment_plane`), oriented towards the camera: the table. Where that plane is
   the floor under the table (much of the view lies higher than `max_height_m` above it), the
   parallel plane of those higher points replaces it (`table_plane`).
2. Keep points between `plane_dist_m` and `max_height_m` above it (the table and
   whatever lies below it, e.g. the floor, are background), and, by hysteresis, lower
   points down to `grow_sigmas` times the table's measured depth noise: these join an
   object they are linked to (its base, the inner bottom of a bowl), and start one only
   as a large linked patch (`flat_min_points_factor` x `min_points`: a book, a plate).
3. Euclidean clustering of the kept points: connected components of the pixel
   grid where 4-neighbours closer than `link_dist_m` + `link_rel` * z + `link_px` * z / fx
   in 3D are linked (the image-grid equivalent of DBSCAN, linear time), or
   Open3D DBSCAN with `method="dbscan"`. A grid link is cut where the surface breaks
   between the two pixels, each side judged by its own neighbouring step
   (`_link_geometry`): a depth step (the link `jump_ratio` x longer than the steps
   beside it), a link leaving both tangent planes by `off_surface_m`, or a concave fold
   sharper than `crease_max` (two objects pressed together). The tolerance above has to
   bridge a few pixels at low resolution; these cuts separate what it would join.
4. Drop clusters with fewer than `min_points` points above `plane_dist_m`; a background
   hole enclosed by one cluster is its concave interior when its median height is above
   half the hysteresis threshold (a bowl), and stays background when it lies on the table
   (the table seen through a torus). Number the clusters 1..N by decreasing size (large
   low patches after the others) and upsample (nearest) to the frame's resolution.
5. With `join_parts` (the adaptation's pseudo-labels): two touching clusters that stand on one
   footprint and reach one top are the parts of one object and are joined (`join_parts`): a cup
   seen from above comes apart at its rim into its outer wall and the inner wall behind it.

Objects that touch along a smooth or convex join (a stack seen from above, two boxes
side by side with level tops) still merge: the known failure mode of this reference.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from mvss_geo.depth_quantisation import quantisation_step, smooth_quantised
from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import backproject

log = logging.getLogger(__name__)

#: a plane with more than this share of the view's points over `max_height_m` above it is the floor
#: under a table (the dominant plane of a view that sees more floor than table), and the table is
#: looked for among those points
FLOOR_ABOVE_SHARE = 0.1
#: ... parallel to the floor within this angle
TABLE_PARALLEL_DEG = 15.0
#: `join_parts`: the two parts together span at most this many x the larger part's footprint diameter
#: (a cup's outer and inner walls share its rim's circle; two objects side by side span both)
JOIN_FOOTPRINT_RATIO = 1.2
#: ... the smaller part's footprint spans at least this share of the larger's (not a small object in a tray)
JOIN_MIN_PART = 0.5
#: ... and their tops (95th percentile of the height above the table) agree within this ratio (not a stack,
#: whose lower object ends where the upper one starts)
JOIN_TOP_RATIO = 0.9


@dataclass
class GeometricSegmenter:
    """Table-plane removal + Euclidean clustering. `segment(frame) -> HxW int32` (0 background, 1..N)."""

    stride: int = 2
    plane_dist_m: float = 0.012
    ransac_iterations: int = 300
    max_height_m: float = 0.4
    link_dist_m: float = 0.01
    link_rel: float = 0.01
    link_px: float = 1.5          # plus this many pixel footprints (z / fx): neighbours of low-resolution images
    min_points: int = 40
    grow_sigmas: float = 2.5      # hysteresis threshold in robust sigmas of the table's heights (0: off)
    flat_min_points_factor: float = 4.0  # a linked patch of hysteresis points this many x min_points is an object
    crease_max: float = 0.4       # cut a link across a concave fold sharper than this (see _link_geometry; 0: off)
    jump_ratio: float = 2.0       # cut a link this many x longer than the steps before and after it (0: off)
    jump_min_m: float = 0.006     # ... when it is also at least this long (a step, not sensor noise)
    off_surface_m: float = 0.003  # cut a link that leaves both sides' tangent planes by more than this (0: off)
    join_parts: bool = False      # join touching clusters with one footprint and one top (step 5)
    dequantise_radius: int = 2    # quantised depth (a lattice of steps): smoothed over this window radius first (0: off)
    method: str = "grid"          # "grid" (connected components on the image) or "dbscan" (Open3D)
    dbscan_eps_m: float = 0.015
    seed: int = 0

    def fit_plane(self, points: np.ndarray) -> Optional[np.ndarray]:
        """RANSAC plane (a, b, c, d) with unit normal pointing towards the camera, or None (< 3 points)."""
        import open3d as o3d

        if len(points) < 3:
            return None
        o3d.utility.random.seed(int(self.seed))
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        plane, _ = pcd.segment_plane(self.plane_dist_m, 3, self.ransac_iterations)
        plane = np.asarray(plane, dtype=np.float64)
        plane /= np.linalg.norm(plane[:3]) + 1e-12
        if plane[3] < 0:  # the camera centre (origin) must lie on the positive side
            plane = -plane
        return plane

    def segment_small(self, depth_m: np.ndarray, K: np.ndarray, plane: Optional[np.ndarray] = None) -> np.ndarray:
        """Labels at the depth image's own size (depth already subsampled to the working resolution).

        plane: the table plane (a, b, c, d), camera on the positive side, if the caller fitted it
        (e.g. with a seeded RANSAC of its own); default: `fit_plane` (Open3D's RANSAC).
        """
        h, w = depth_m.shape
        if self.dequantise_radius > 0:
            step = quantisation_step(depth_m)
            if step > 0:
                depth_m = smooth_quantised(depth_m, step, self.dequantise_radius)
        xyz = backproject(depth_m, K)
        valid = depth_m > 0
        labels = np.zeros((h, w), dtype=np.int32)
        if plane is None:
            plane = self.fit_plane(xyz[valid])
        if plane is None:
            return labels
        plane = self.table_plane(xyz[valid], plane)
        height = np.where(valid, xyz @ plane[:3] + plane[3], 0.0)
        strong = valid & (height > self.plane_dist_m) & (height < self.max_height_m)
        if strong.sum() < self.min_points:
            return labels
        grow = self.grow_height(height, valid)
        fg = valid & (height > grow) & (height < self.max_height_m)
        comp = self._cluster_grid(xyz, fg, float(K[0, 0])) if self.method == "grid" else self._cluster_dbscan(xyz, fg)
        counts = np.bincount(comp[strong & (comp >= 0)], minlength=int(comp.max()) + 1)
        order = [i for i in np.argsort(-counts, kind="stable") if counts[i] >= self.min_points]
        remap = np.zeros(len(counts) + 1, dtype=np.int32)
        remap[np.array(order, dtype=np.int64)] = np.arange(1, len(order) + 1, dtype=np.int32)
        labels[comp >= 0] = remap[comp[comp >= 0]]
        if grow < self.plane_dist_m:
            self._fill_interiors(labels, height, valid, 0.5 * grow)
            if self.flat_min_points_factor > 0:
                self._add_flat_objects(labels, comp, counts)
        if self.join_parts:
            labels = join_parts(labels, xyz, height, valid, plane[:3])
        return labels

    def table_plane(self, points: np.ndarray, plane: np.ndarray) -> np.ndarray:
        """`plane`, or the table standing on it where `plane` is the floor: while over FLOOR_ABOVE_SHARE of
        the points lie more than `max_height_m` above the plane, the plane of those points (seeded
        `ransac_plane`) replaces it, if it is parallel within TABLE_PARALLEL_DEG and holds at least
        FLOOR_ABOVE_SHARE of all the points."""
        for _ in range(2):
            high = points[points @ plane[:3] + plane[3] > self.max_height_m]
            if len(high) <= FLOOR_ABOVE_SHARE * len(points):
                break
            table = ransac_plane(high, self.plane_dist_m, seed=self.seed)
            if table is None or abs(float(table[:3] @ plane[:3])) < np.cos(np.radians(TABLE_PARALLEL_DEG)):
                break
            if (np.abs(points @ table[:3] + table[3]) <= self.plane_dist_m).sum() < FLOOR_ABOVE_SHARE * len(points):
                break
            log.debug("geometric segmenter: the plane found is the floor under a table; the table replaces it")
            plane = table
        return plane

    def grow_height(self, height: np.ndarray, valid: np.ndarray) -> float:
        """The hysteresis threshold: `grow_sigmas` robust sigmas (1.4826 x median |height|) of the
        points on the table, at most `plane_dist_m` (a noisy far table keeps the single threshold)."""
        on_table = np.abs(height[valid])
        on_table = on_table[on_table <= self.plane_dist_m]
        if self.grow_sigmas <= 0 or len(on_table) == 0:
            return self.plane_dist_m
        return float(min(self.plane_dist_m, self.grow_sigmas * 1.4826 * np.median(on_table)))

    def _add_flat_objects(self, labels: np.ndarray, comp: np.ndarray, counts: np.ndarray) -> None:
        """In place: linked patches of hysteresis points without `min_points` points above `plane_dist_m`
        but with `flat_min_points_factor` x `min_points` points still background after the interiors were
        filled become objects (a book, a plate), numbered after the others by decreasing size."""
        free = (comp >= 0) & (labels == 0)
        sizes = np.bincount(comp[free], minlength=len(counts))
        flat = [i for i in np.argsort(-sizes, kind="stable")
                if counts[i] < self.min_points and sizes[i] >= self.flat_min_points_factor * self.min_points]
        if not flat:
            return
        remap = np.zeros(len(counts) + 1, dtype=np.int32)
        remap[np.array(flat, dtype=np.int64)] = np.arange(1, len(flat) + 1, dtype=np.int32) + labels.max()
        new = free & (remap[np.maximum(comp, 0)] > 0)
        labels[new] = remap[comp[new]]

    @staticmethod
    def _fill_interiors(labels: np.ndarray, height: np.ndarray, valid: np.ndarray, above_m: float) -> None:
        """In place: background holes enclosed by one segment whose median height exceeds above_m (or
        without depth) join it."""
        for sid, box in enumerate(ndimage.find_objects(labels), start=1):
            if box is None:
                continue
            own = labels[box] == sid
            holes, n = ndimage.label(ndimage.binary_fill_holes(own) & (labels[box] == 0))
            if n == 0:
                continue
            med = _label_medians(height[box], np.where(valid[box] & np.isfinite(height[box]), holes, 0), n)
            fill = np.isnan(med) | (med > above_m)
            inside = fill[np.maximum(holes - 1, 0)] & (holes > 0)
            labels[box][inside] = sid

    def _cluster_grid(self, xyz: np.ndarray, fg: np.ndarray, fx: float) -> np.ndarray:
        h, w = fg.shape
        index = np.full((h, w), -1, dtype=np.int64)
        index[fg] = np.arange(int(fg.sum()))
        rows, cols = [], []
        z = xyz[..., 2]
        for dy, dx in ((0, 1), (1, 0)):
            a = fg[: h - dy, : w - dx] & fg[dy:, dx:]
            d = np.linalg.norm(xyz[: h - dy, : w - dx] - xyz[dy:, dx:], axis=-1)
            zz = z[: h - dy, : w - dx]
            tol = self.link_dist_m + self.link_rel * zz + self.link_px * zz / fx
            a &= d < tol
            if self.jump_ratio > 0 or self.off_surface_m > 0 or self.crease_max > 0:
                concavity, off_surface, jump = _link_geometry(xyz, fg, dy, dx)
                if self.jump_ratio > 0:
                    a &= (jump <= self.jump_ratio) | (d < self.jump_min_m)
                if self.off_surface_m > 0:
                    a &= off_surface <= self.off_surface_m
                if self.crease_max > 0:
                    a &= concavity <= self.crease_max
            rows.append(index[: h - dy, : w - dx][a])
            cols.append(index[dy:, dx:][a])
        n = int(fg.sum())
        r, c = np.concatenate(rows), np.concatenate(cols)
        graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n))
        _, comp = connected_components(graph, directed=False)
        out = np.full((h, w), -1, dtype=np.int64)
        out[fg] = comp
        return out

    def _cluster_dbscan(self, xyz: np.ndarray, fg: np.ndarray) -> np.ndarray:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[fg].astype(np.float64)))
        comp = np.asarray(pcd.cluster_dbscan(self.dbscan_eps_m, 8))
        out = np.full(fg.shape, -1, dtype=np.int64)
        out[fg] = comp  # DBSCAN noise stays -1
        return out

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        """HxW int32 labels at the frame's resolution: 0 background (table, floor, no depth), 1..N objects."""
        s = max(1, int(self.stride))
        depth = frame.depth_m[::s, ::s]
        K = np.array(frame.K, dtype=np.float64)
        K[:2] /= s  # pixel (i*s, j*s) -> (i, j): x' = x / s (the same as geometry._scale_K)
        small = self.segment_small(np.where(np.isfinite(depth), depth, 0).astype(np.float32), K)
        if s == 1:
            return small
        rows = np.minimum(np.arange(frame.height) // s, small.shape[0] - 1)
        cols = np.minimum(np.arange(frame.width) // s, small.shape[1] - 1)
        return small[rows[:, None], cols[None, :]].astype(np.int32)


def ransac_plane(points: np.ndarray, dist_m: float = 0.012, iterations: int = 200, seed: int = 0,
                 max_points: int = 4000) -> Optional[np.ndarray]:
    """RANSAC plane (a, b, c, d), unit normal, camera origin on the positive side; None below 3 points.

    numpy and seeded, so it is bit-reproducible (open3d's `segment_plane`, used by `fit_plane`, runs its
    hypotheses in parallel and is not: a resumed adaptation run would differ).
    Hypotheses are scored on at most `max_points` points (a seeded subsample); the best plane is
    refined by least squares on its inliers among all points.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return None
    rng = np.random.default_rng(int(seed))
    sub = pts if len(pts) <= max_points else pts[rng.choice(len(pts), max_points, replace=False)]
    tri = sub[rng.integers(0, len(sub), (iterations, 3))]                 # iterations x 3 x 3
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return None
    n, tri = n[ok] / norm[ok, None], tri[ok]
    d = -(n * tri[:, 0]).sum(1)
    inliers = (np.abs(sub @ n.T + d) <= dist_m).sum(0)
    best = int(np.argmax(inliers))
    plane = np.append(n[best], d[best])
    close = np.abs(pts @ plane[:3] + plane[3]) <= dist_m
    if close.sum() >= 3:                                                  # least-squares refinement
        c = pts[close].mean(0)
        normal = np.linalg.svd(pts[close] - c, full_matrices=False)[2][-1]
        plane = np.append(normal, -normal @ c)
    plane /= np.linalg.norm(plane[:3]) + 1e-12
    if plane[3] < 0:
        plane = -plane
    return plane


def join_parts(labels: np.ndarray, xyz: np.ndarray, height: np.ndarray, valid: np.ndarray,
               normal: np.ndarray) -> np.ndarray:
    """Labels with the parts of one object joined: two clusters that touch in the image (8-neighbours),
    whose footprints on the table (their valid points projected along the plane's `normal`) together span
    at most JOIN_FOOTPRINT_RATIO x the larger one's diameter, the smaller spanning at least JOIN_MIN_PART of
    it, and whose tops (95th percentile of `height`) agree within JOIN_TOP_RATIO. All are then
    renumbered 1..N by decreasing size (ties: the lower number first)."""
    ids = np.unique(labels[labels > 0])
    if len(ids) < 2:
        return labels
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    footprint = np.stack([xyz @ u, xyz @ np.cross(normal, u)], axis=-1)
    parts: dict[int, Optional[tuple]] = {}

    def part(j: int) -> Optional[tuple]:
        """(footprint hull, its diameter, top) of cluster j, None with fewer than 5 valid points."""
        if j not in parts:
            m = (labels == j) & valid
            parts[j] = None
            if m.sum() >= 5:
                hull = _hull_points(footprint[m])
                parts[j] = (hull, _diameter(hull), float(np.percentile(height[m], 95)))
        return parts[j]

    joins = []
    for a, b in _touching_pairs(labels):
        pa, pb = part(a), part(b)
        if pa is None or pb is None or not JOIN_TOP_RATIO <= pa[2] / max(pb[2], 1e-6) <= 1 / JOIN_TOP_RATIO:
            continue
        small, large = sorted((pa[1], pb[1]))
        if small < JOIN_MIN_PART * large:
            continue
        if _diameter(_hull_points(np.concatenate([pa[0], pb[0]]))) <= JOIN_FOOTPRINT_RATIO * large:
            joins.append((a, b))
    n = int(labels.max()) + 1
    rows, cols = np.array(joins, dtype=np.int64).reshape(-1, 2).T
    _, group = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    joined = np.where(labels > 0, group[np.maximum(labels, 0)], -1)
    kept, sizes = np.unique(joined[joined >= 0], return_counts=True)
    remap = np.zeros(n, dtype=labels.dtype)
    remap[kept[np.argsort(-sizes, kind="stable")]] = np.arange(1, len(kept) + 1)
    return np.where(labels > 0, remap[np.maximum(joined, 0)], labels)


def _touching_pairs(labels: np.ndarray) -> list[tuple[int, int]]:
    """(a, b), a < b, of the clusters (> 0) that are 8-neighbours somewhere in the image."""
    h, w = labels.shape
    found = []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = labels[: h - dy, max(0, -dx): w - max(0, dx)]
        b = labels[dy:, max(0, dx): w + min(0, dx)]
        touch = (a > 0) & (b > 0) & (a != b)
        found.append(np.stack([np.minimum(a[touch], b[touch]), np.maximum(a[touch], b[touch])], axis=1))
    pairs = np.unique(np.concatenate(found), axis=0)
    return [(int(a), int(b)) for a, b in pairs]


def _hull_points(points: np.ndarray) -> np.ndarray:
    """The vertices of the 2D convex hull of `points` (all of them when degenerate)."""
    from scipy.spatial import ConvexHull, QhullError

    if len(points) < 3:
        return points
    try:
        return points[ConvexHull(points).vertices]
    except QhullError:
        return points


def _diameter(points: np.ndarray) -> float:
    """Largest distance between two of `points` (hull vertices: a few dozen)."""
    return float(np.sqrt(((points[:, None] - points[None]) ** 2).sum(-1).max())) if len(points) else 0.0


def _label_medians(values: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    """Median of `values` over each label 1..n (0: not counted), NaN for a label without values; the
    values np.median gives (the mean of the two middle ones for an even count)."""
    keep = labels > 0
    lab, val = labels[keep], values[keep]
    order = np.lexsort((val, lab))
    val = val[order]
    counts = np.bincount(lab, minlength=n + 1)[1:]
    start = np.cumsum(counts) - counts
    out = np.full(n, np.nan, dtype=np.result_type(values.dtype, np.float32))
    has = counts > 0
    lo = start[has] + (counts[has] - 1) // 2
    hi = start[has] + counts[has] // 2
    out[has] = (val[lo] + val[hi]) / 2
    return out


def _link_geometry(xyz: np.ndarray, ok: np.ndarray, dy: int, dx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shape of the link from each pixel a to its neighbour b = a + (dy, dx), as (h-dy) x (w-dx) arrays
    (0, the link kept, where a side has no normal: at an object's outline, where one-sided normals
    proved too noisy). Each side is seen from its own side of the link: a through the step that ends
    at a, b through the step that starts at b, so the normals do not straddle it.

    - concavity: (n_a - n_b) . unit(b - a) with camera-facing normals; about 0 on a plane or a smooth
      surface, negative on a convex edge, large where the surface folds towards the camera (two
      objects pressed together, a box against its neighbour);
    - off_surface: min(|(b - a) . n_a|, |(b - a) . n_b|), how far the link leaves both tangent planes;
    - jump: |b - a| over the longer of the two side steps: well above 1 at a depth step between an
      object and the one behind it, about 1 on a surface however oblique.
    """
    h, w, _ = xyz.shape
    # component planes (x, y, z) throughout: the same arithmetic in the same order as on H x W x 3 vectors
    # (np.cross, np.linalg.norm), without their copies and strided reductions
    p = [np.where(ok, xyz[..., c], np.nan) for c in range(3)]
    before = [np.full_like(c, np.nan) for c in p]    # p[i] - p[i - step] (the step that ends at i)
    across = [np.full_like(c, np.nan) for c in p]    # central difference across the link direction
    after = [np.full_like(c, np.nan) for c in p]     # p[i + step] - p[i] (the step that starts at i)
    for c in range(3):
        if dx:
            before[c][:, 1:] = p[c][:, 1:] - p[c][:, :-1]
            after[c][:, :-1] = before[c][:, 1:]
            across[c][1:-1] = p[c][2:] - p[c][:-2]
        else:
            before[c][1:] = p[c][1:] - p[c][:-1]
            after[c][:-1] = before[c][1:]
            across[c][:, 1:-1] = p[c][:, 2:] - p[c][:, :-2]

    def norm(v: list[np.ndarray]) -> np.ndarray:
        return np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    def dot(a: list[np.ndarray], b: list[np.ndarray]) -> np.ndarray:
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    def camera_facing_normal(step: list[np.ndarray], rows: slice, cols: slice) -> list[np.ndarray]:
        a, b = [c[rows, cols] for c in step], [c[rows, cols] for c in across]
        n = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        length = norm(n) + 1e-12
        n = [c / length for c in n]
        flip = dot(n, [c[rows, cols] for c in p]) > 0
        return [np.where(flip, -c, c) for c in n]

    first, second = (slice(0, h - dy), slice(0, w - dx)), (slice(dy, h), slice(dx, w))
    na = camera_facing_normal(before, *first)
    nb = camera_facing_normal(after, *second)
    link = [c[second] - c[first] for c in p]
    length = norm(link)
    with np.errstate(invalid="ignore", divide="ignore"):
        side = np.fmax(norm([c[first] for c in before]), norm([c[second] for c in after]))
        jump = length / side
        off_surface = np.minimum(np.abs(dot(na, link)), np.abs(dot(nb, link)))
        concavity = dot([a - b for a, b in zip(na, nb)], link) / length
    return (np.nan_to_num(concavity, nan=0.0), np.nan_to_num(off_surface, nan=0.0),
            np.nan_to_num(jump, nan=0.0, posinf=0.0))
