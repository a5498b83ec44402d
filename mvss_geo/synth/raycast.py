"""Ray casting of a full image, optionally adaptive (casts about a third of the rays, same result).

Adaptive casting traces every other pixel of every other row first. A 2x2 cell whose four
corner rays hit the same plane of the same geometry (same normal and plane offset; in
practice one triangle or two coplanar ones) takes the ray/plane intersection for its
other pixels, which is exact for that plane; all pixels of the other cells are traced.
With `levels` > 1 the same step is applied from a sparser grid (every 4th pixel, ...).
The one difference from a full trace: a surface smaller than about 2**levels pixels that
falls entirely between four corner rays on one plane is missed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from mvss_geo.synth.textures import put_rows

INVALID_ID = o3d.t.geometry.RaycastingScene.INVALID_ID


@dataclass
class Hits:
    """Per-pixel first hits (H x W; misses have t = inf and gid = INVALID_ID)."""

    t: np.ndarray        # float32 ray parameter (= depth for rays with unit camera z)
    gid: np.ndarray      # uint32 geometry id
    normal: np.ndarray   # H x W x 3 float32 triangle normal (world)
    n_dot_d: np.ndarray  # float32 normal . ray direction (shading and incidence reuse it)


def _cast(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray, threads: int):
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs
    hit = rc.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=threads)
    return hit["t_hit"].numpy(), hit["geometry_ids"].numpy(), hit["primitive_normals"].numpy()


def cast_full(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray, threads: int = 1) -> Hits:
    """Trace every pixel. dirs: H x W x 3 float32 world ray directions."""
    h, w = dirs.shape[:2]
    t, g, n = _cast(rc, origin, dirs.reshape(-1, 3), threads)
    nd = np.einsum("ij,ij->i", n, dirs.reshape(-1, 3))
    return Hits(t.reshape(h, w), g.reshape(h, w), n.reshape(h, w, 3), nd.reshape(h, w))


def _expand(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Coarse (ceil(h/2), ceil(w/2), ...) -> (h, w, ...) by 2x2 replication."""
    out = np.repeat(np.repeat(a, 2, axis=0), 2, axis=1)
    return out if out.shape[:2] == (h, w) else np.ascontiguousarray(out[:h, :w])


def _plane_offset(t: np.ndarray, g: np.ndarray, n: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """n . p of each hit point p = origin + t dirs (0 where the ray missed)."""
    with np.errstate(invalid="ignore"):
        p = origin + np.where(g == INVALID_ID, 0.0, t)[..., None] * dirs
    return np.einsum("...k,...k->...", n, p)


def _refine(rc, origin: np.ndarray, dirs: np.ndarray, coarse: Hits, off_c: np.ndarray, threads: int,
            last: bool = False):
    """Hits on the full grid `dirs` (H x W x 3) from hits on its even-row, even-column sub-grid.

    Returns (hits, plane offsets); the offsets are only computed when not `last`.
    """
    h, w = dirs.shape[:2]
    tc, gc, nc = coarse.t, coarse.gid, coarse.normal
    hc, wc = gc.shape
    miss = gc == INVALID_ID

    def same(a: tuple, b: tuple) -> np.ndarray:
        return (gc[a] == gc[b]) & (miss[a] | ((np.einsum("ijk,ijk->ij", nc[a], nc[b]) > 1.0 - 1e-6)
                                               & (np.abs(off_c[a] - off_c[b]) < 1e-5)))

    c00 = (slice(0, -1), slice(0, -1))
    uniform = same(c00, (slice(0, -1), slice(1, None))) & same(c00, (slice(1, None), slice(0, -1))) \
        & same(c00, (slice(1, None), slice(1, None)))
    need_cell = np.ones((hc, wc), dtype=bool)
    need_cell[:-1, :-1] = ~uniform
    need = _expand(need_cell, h, w)
    need[::2, ::2] = False  # corner pixels are traced already

    g = _expand(gc, h, w)
    n = _expand(nc, h, w)
    off = None if last else _expand(off_c, h, w)
    # ray/plane intersection: t = (n . p_corner - n . origin) / (n . d), the numerator per cell
    num = off_c - nc @ origin.astype(np.float32)
    num[miss] = np.inf
    nd = np.einsum("ijk,ijk->ij", n, dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _expand(num, h, w) / nd
    t[::2, ::2] = tc
    idx = np.flatnonzero(need)
    if idx.size:
        d2 = dirs.reshape(-1, 3).take(idx, axis=0)
        t2, g2, n2 = _cast(rc, origin, d2, threads)
        t.reshape(-1)[idx] = t2
        g.reshape(-1)[idx] = g2
        put_rows(n.reshape(-1, 3), idx, n2)
        nd.reshape(-1)[idx] = np.einsum("ij,ij->i", n2, d2)
        if not last:
            off.reshape(-1)[idx] = _plane_offset(t2, g2, n2, origin, d2)
    return Hits(t.astype(np.float32, copy=False), g, n, nd), off


def cast_adaptive(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray,
                  threads: int = 1, levels: int = 1) -> Hits:
    """Trace a sub-grid of pixels every 2**levels rows and columns, then refine level by level (module doc).

    levels=1: a surface has to be under about 2 pixels to be missed; levels=2: under about 4.
    """
    step = 2 ** levels
    dc = np.ascontiguousarray(dirs[::step, ::step])
    t, g, n = _cast(rc, origin, dc.reshape(-1, 3), threads)
    shape = dc.shape[:2]
    hits = Hits(t.reshape(shape), g.reshape(shape), n.reshape(*shape, 3), None)
    off = _plane_offset(hits.t, hits.gid, hits.normal, origin, dc)
    for level in range(levels - 1, -1, -1):
        s = 2 ** level
        grid = np.ascontiguousarray(dirs[::s, ::s]) if s > 1 else np.ascontiguousarray(dirs)
        hits, off = _refine(rc, origin, grid, hits, off, threads, last=level == 0)
    return hits
