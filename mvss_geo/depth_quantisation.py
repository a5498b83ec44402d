"""Quantised depth: detect it, measure its step, smooth it in inverse depth.

Structured-light and stereo depth cameras measure disparity, which they round to a fraction of a pixel
(Kinect v1: 1/8 px); depth comes out on a lattice whose spacing grows as z^2 (about 0.003 z^2 m, 9 mm
at 1.8 m). A surface then reads as flat terraces with steps between them, and anything that looks at
depth differences between neighbouring pixels (normals, folds, steps) sees an edge at every step. In
inverse depth u = 1 / z the lattice is uniform (du = dz / z^2), so one edge-preserving mean over the
neighbours within a few steps turns the terraces back into the surface and leaves real depth edges,
which span many steps, alone.

Detection is by the data, not by the camera's name: on a lattice the inverse depths of neighbouring
pixels differ by whole numbers of one step, which continuous noise never does (the synthetic sensor
adds its Gaussian noise after its rounding, so its depth is not on a lattice).
"""
from __future__ import annotations

import numpy as np

#: mean cos(2 pi du / step) over neighbour differences of up to a few steps above which inverse depth is
#: read as lying on a lattice of that step (1 on an exact lattice, about 0 on continuous noise; the
#: 7-Scenes kitchen 0.91-0.95, the tote, UCN frames and the synthetic sensor at most 0.7)
LATTICE_COHERENCE = 0.8
#: neighbours closer than this share of their depth count as one smooth surface for the statistics
SMOOTH_REL = 0.03
#: differences of up to this many steps are used (nearer neighbours say more about the lattice)
MAX_STEPS = 4


def _neighbour_differences(depth_m: np.ndarray) -> np.ndarray:
    """|u_a - u_b| (u = 1 / z) of valid 4-neighbours on one smooth surface, nonzero ones only."""
    out = []
    for a, b in ((depth_m[:, :-1], depth_m[:, 1:]), (depth_m[:-1], depth_m[1:])):
        ok = (a > 0) & (b > 0) & (np.abs(a - b) < SMOOTH_REL * a)
        du = np.abs(1.0 / a[ok] - 1.0 / b[ok])
        out.append(du[du > 0])
    return np.concatenate(out)


def quantisation_step(depth_m: np.ndarray) -> float:
    """The depth image's lattice spacing in inverse depth (1/m: the step at depth z is about this x z^2 m),
    or 0 when its inverse depth does not lie on a lattice (or too few neighbours differ to say).

    The smallest differences between neighbours (10th percentile) give a first step; every difference
    divided by its number of steps refines it; the lattice is there when the differences are whole
    numbers of that step (`LATTICE_COHERENCE`)."""
    d = np.asarray(depth_m, dtype=np.float64)
    du = _neighbour_differences(np.where(np.isfinite(d), d, 0.0))
    if len(du) < 100:
        return 0.0
    first = float(np.percentile(du, 10))
    k = np.rint(du / first)
    near = (k >= 1) & (k <= MAX_STEPS)
    if near.sum() < 100:
        return 0.0
    step = float(np.median(du[near] / k[near]))
    near = du <= MAX_STEPS * step
    coherence = float(np.mean(np.cos(2 * np.pi * du[near] / step)))
    return step if coherence >= LATTICE_COHERENCE else 0.0


def _limited_slope(u: np.ndarray, valid: np.ndarray, axis: int, r: int) -> np.ndarray:
    """Slope of u per pixel along `axis`, over r pixels: of the two one-sided slopes the one of smaller
    magnitude (a depth edge on one side does not tilt the other side's surface), the one there is at
    the image border or beside missing depth, 0 with neither."""
    n = u.shape[axis]

    def cut(a: slice) -> tuple:
        return (a, slice(None)) if axis == 0 else (slice(None), a)

    fwd = np.full(u.shape, np.inf)
    bwd = np.full(u.shape, np.inf)
    if n > r:
        ahead, here = cut(slice(r, n)), cut(slice(0, n - r))
        step = np.where(valid[ahead] & valid[here], (u[ahead] - u[here]) / r, np.inf)
        fwd[here] = step
        bwd[ahead] = step
    slope = np.where(np.abs(fwd) <= np.abs(bwd), fwd, bwd)
    return np.where(np.isfinite(slope), slope, 0.0)


def smooth_quantised(depth_m: np.ndarray, step: float, radius: int = 2, cutoff_steps: float = 2.5) -> np.ndarray:
    """Inverse depth re-estimated from the neighbours of a (2 radius + 1)^2 window that lie within
    `cutoff_steps` x `step` (1/m) of the centre's tangent plane, each carried back to the centre along
    that plane, then averaged: terraces are averaged back into their surface, depth edges of more steps
    than that are kept. Inverse depth is affine in the pixel coordinates on a plane, so the estimate
    is unbiased there even where the window is cut by an edge or the image border (a weight falling
    with the difference to the centre, as in a bilateral filter, would pull each pixel back to its own
    terrace). The tangent plane's slopes are the smaller one-sided slopes over `radius` pixels
    (`_limited_slope`), so a depth edge beside a pixel does not tilt it. Pixels without depth (<= 0 or
    not finite) stay as they are and are not used. Same shape and dtype as `depth_m`."""
    d = np.asarray(depth_m)
    valid = np.isfinite(d) & (d > 0)
    if step <= 0 or radius <= 0 or not valid.any():
        return d.copy()
    u = np.where(valid, 1.0 / np.where(valid, d, 1.0), 0.0)
    gy, gx = _limited_slope(u, valid, 0, radius), _limited_slope(u, valid, 1, radius)
    h, w = u.shape
    up = np.pad(u, radius)
    vp = np.pad(valid, radius)
    total = np.zeros_like(u)
    count = np.zeros_like(u)
    cutoff = cutoff_steps * step
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            window = (slice(radius + dy, radius + dy + h), slice(radius + dx, radius + dx + w))
            carried = up[window] - gy * dy - gx * dx          # the neighbour moved to the centre along the plane
            use = vp[window] & (np.abs(carried - u) <= cutoff)
            total += np.where(use, carried, 0.0)
            count += use
    out = d.copy()
    out[valid] = (1.0 / (total[valid] / count[valid])).astype(d.dtype)
    return out
