"""One-pixel gaps in registered depth: find and fill them.

Depth that a driver registers into the colour camera by splatting each depth sample to its
colour pixel, without filling what falls between, comes out as a lattice: valid depth crossed by
rows and columns of zeros one pixel wide wherever the two cameras' pixel grids slip against each
other. A third of the pixels may be left valid that way. Pixel-connected processing (Euclidean
clustering, a network's valid-depth share, frame-to-model fitness) then sees every surface broken
into fragments.

A gap pixel is a pixel without depth whose two neighbours across it, left and right or above and
below, both have depth and agree (within `ABS_TOL_M` + `REL_TOL` of the nearer); it is filled with
their mean. Gaps at depth edges, where the neighbours disagree, and holes wider than a pixel stay
holes. Two rounds of a vertical then a horizontal pass also close the crossings of a gap row and
a gap column.
"""
from __future__ import annotations

import numpy as np

#: neighbours across a gap agree within ABS_TOL_M + REL_TOL x the nearer depth
ABS_TOL_M = 0.005
REL_TOL = 0.03
#: share of gap pixels above which a sequence's depth is taken to be a splatted lattice (`gap_share`
#: measured: 20-23 % on a splatted sequence; at most 0.11 % on Kinect 7-Scenes, 0.13 % on UCN's frames,
#: 1.0 % on the synthetic sensor model, whose one-pixel holes lie at object edges)
LATTICE_SHARE = 0.05


def _views(depth_m: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixels, their neighbours before, after) across `axis` as views of the inner rows or columns."""
    if axis == 0:
        return depth_m[1:-1], depth_m[:-2], depth_m[2:]
    return depth_m[:, 1:-1], depth_m[:, :-2], depth_m[:, 2:]


def _gaps(mid: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mask of the gap pixels of `mid` between neighbours `a` and `b` (in-place steps: this runs per frame)."""
    gap = mid <= 0
    gap &= a > 0
    gap &= b > 0
    tol = np.minimum(a, b)
    tol *= np.float32(REL_TOL)
    tol += np.float32(ABS_TOL_M)
    gap &= np.abs(a - b) <= tol
    return gap


def gap_share(depth_m: np.ndarray) -> float:
    """Share of the pixels that are one-pixel gaps (across either axis) between agreeing valid depth."""
    d = np.asarray(depth_m, dtype=np.float32)
    gap = np.zeros(d.shape, bool)
    gap[1:-1] |= _gaps(*_views(d, 0))
    gap[:, 1:-1] |= _gaps(*_views(d, 1))
    return float(gap.mean())


def fill_gaps(depth_m: np.ndarray, rounds: int = 2) -> np.ndarray:
    """A copy of `depth_m` (H x W metres, 0 = none) with its one-pixel gaps filled (module docstring)."""
    out = np.array(depth_m, dtype=np.float32, copy=True)
    for _ in range(rounds):
        for axis in (0, 1):
            mid, a, b = _views(out, axis)
            gap = _gaps(mid, a, b)
            mean = a + b
            mean *= np.float32(0.5)
            np.copyto(mid, mean, where=gap)
    return out
