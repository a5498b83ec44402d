"""Table repainting: labelled training images shown with their table in random textures.

An adaptation watches one video, i.e. one table, and its replayed pretraining images all have plain
tables. On a table with another texture (a checker board, a wood grain) the adapted network's embeddings
of that texture spread and mean shift cuts the table into false objects. Repainting the pixels that an
image's labels call background *and* that lie on its table plane with a random pattern teaches that a
planar surface under the objects is background whatever it looks like. The pattern is a function of
each pixel's 3D point (so it follows the plane in perspective, as a real texture does); the original
brightness is kept as shading. Used on the replayed pretrain-domain images (adapt.mvss.replay), whose
labels are that domain's own, never the video's.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from adapt.preprocess import PIXEL_MEAN_RGB
from mvss_geo.geometric_segmenter import ransac_plane

#: the pattern families drawn from (uniformly)
PATTERNS = ("flat", "stripes", "checker", "waves", "blotches")
#: pattern period range in metres (log-uniform): from a fine weave to large tiles
PERIOD_M = (0.008, 0.12)
#: pixels within this distance of the view's plane count as table
ON_PLANE_M = 0.01
#: background holes without depth up to about this size (pixels) inside the table are repainted too
HOLE_PX = 31


def table_region(xyz: np.ndarray, valid: np.ndarray, labels: np.ndarray, K: np.ndarray,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(mask H x W, points H x W x 3) of the table of one labelled view: background (label 0) within
    ON_PLANE_M of the plane fitted to the background's points, plus background pixels without depth
    inside the table (their points are their rays' intersections with the plane), so that no hole keeps
    its original colour. xyz: H x W x 3 camera-frame points."""
    h, w = labels.shape
    bg = (labels == 0) & valid
    plane = ransac_plane(xyz[bg], seed=seed)
    if plane is None:
        return np.zeros((h, w), dtype=bool), np.zeros((h, w, 3), np.float32)
    on = bg & (np.abs(xyz @ plane[:3] + plane[3]) <= ON_PLANE_M)
    near = cv2.morphologyEx(on.astype(np.uint8), cv2.MORPH_CLOSE,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (HOLE_PX, HOLE_PX))) > 0
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = -plane[3] / (rays @ plane[:3])
    hole = near & ~valid & (labels == 0) & np.isfinite(scale) & (scale > 0)
    points = np.where(on[..., None], xyz, rays * np.where(hole, scale, 0)[..., None]).astype(np.float32)
    return on | hole, points


def pattern_values(points: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """Values in [0, 1] of a random pattern of `kind` at N x 3 points (metres)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q                                                     # a random rotation of the pattern
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    uvw = points @ rot.T + rng.uniform(0, 1, 3)
    period = float(np.exp(rng.uniform(*np.log(PERIOD_M))))
    a, b = uvw[:, 0] / period, uvw[:, 1] / period
    if kind == "flat":
        return np.zeros(len(points))
    if kind == "stripes":
        return (np.floor(a) % 2).astype(np.float64)
    if kind == "checker":
        return ((np.floor(a) + np.floor(b)) % 2).astype(np.float64)
    # waves / blotches: a sum of three plane waves of random direction around the period
    dirs = rng.normal(size=(3, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = 2 * np.pi / (period * rng.uniform(0.6, 1.6, 3))
    phase = rng.uniform(0, 2 * np.pi, 3)
    s = np.sin((uvw @ dirs.T) * freq + phase).sum(1) / 3.0
    if kind == "waves":
        return 0.5 + 0.5 * s
    if kind == "blotches":
        return (s > rng.uniform(-0.3, 0.3)).astype(np.float64)
    raise ValueError(f"unknown pattern {kind!r}")


def repaint_table(rgb: torch.Tensor, points: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """A copy of the network colour `rgb` (3xHxW, mean-subtracted, 0..1 scale) with the pixels of `mask`
    painted with a random pattern of two random colours at their `points` (H x W x 3), shaded by their
    original brightness."""
    out = rgb.clone()
    n = int(mask.sum())
    if n == 0:
        return out
    pts = points[mask].astype(np.float64)                              # N x 3 camera-frame points
    kind = PATTERNS[int(rng.integers(len(PATTERNS)))]
    t = pattern_values(pts, kind, rng)[:, None]
    c1, c2 = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    colour = c1 * (1 - t) + c2 * t                                     # N x 3
    orig = rgb.numpy()[:, mask].T + PIXEL_MEAN_RGB
    lum = orig.mean(1)
    shade = np.clip(lum / max(float(np.median(lum)), 1e-3), 0.5, 1.5)[:, None]
    new = np.clip(colour * shade + rng.normal(0, 0.02, colour.shape), 0, 1) - PIXEL_MEAN_RGB
    out[:, torch.from_numpy(mask)] = torch.from_numpy(new.T.astype(np.float32))
    return out
