"""Ray casting of a full image, optionally adaptive (traces under a fifth of the rays, same result).

Adaptive casting traces every 2**levels-th pixel of every 2**levels-th row first, then refines
one level at a time: the traced pixels are the even rows and columns of the next finer grid.
A 2x2 cell whose four corner rays hit the same plane of the same geometry (same normal and
plane offset; in practice one triangle or two coplanar ones) takes the ray/plane intersection
for its other pixels, which is exact for that plane. In a cell whose corners all hit one
geometry but on several planes (facets of a curved surface), the pixel between two corners
on one plane (top edge, left edge, or centre of the main diagonal) takes that plane the same
way; all other pixels (silhouettes, facet edges) are traced. The one difference from a full
trace: a surface smaller than about 2**levels pixels that falls entirely between corner
rays on one plane is missed (or, on a non-convex mesh, a fold of the same mesh).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import open3d as o3d

INVALID_ID = o3d.t.geometry.RaycastingScene.INVALID_ID


@dataclass
class Hits:
    """Per-pixel first hits (H x W; misses have t = inf, gid = INVALID_ID and a zero normal)."""

    t: np.ndarray        # float32 ray parameter (= depth for rays with unit camera z)
    gid: np.ndarray      # uint32 geometry id
    normal: Optional[np.ndarray]   # H x W x 3 float32 triangle normal (world); None when not asked for
    n_dot_d: np.ndarray  # float32 normal . ray direction (shading and incidence reuse it)
    n_dot_l: Optional[np.ndarray] = None  # float32 normal . light direction, when a light was given


def _cast(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray, threads: int):
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs
    hit = rc.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=threads)
    return hit["t_hit"].numpy(), hit["geometry_ids"].numpy(), hit["primitive_normals"].numpy()


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (..., 3) arrays (explicit: 2x faster than einsum on strided views)."""
    out = a[..., 0] * b[..., 0]
    out += a[..., 1] * b[..., 1]
    out += a[..., 2] * b[..., 2]
    return out


def cast_full(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray, threads: int = 1,
              light: Optional[np.ndarray] = None) -> Hits:
    """Trace every pixel. dirs: H x W x 3 float32 world ray directions; light: unit vector (for n_dot_l)."""
    h, w = dirs.shape[:2]
    t, g, n = _cast(rc, origin, dirs.reshape(-1, 3), threads)
    nd = _dot3(n, dirs.reshape(-1, 3))
    nl = None if light is None else (n @ np.asarray(light, np.float32)).reshape(h, w)
    return Hits(t.reshape(h, w), g.reshape(h, w), n.reshape(h, w, 3), nd.reshape(h, w), nl)


def _pdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product of planar 3-vectors (3 x ... arrays, any strides)."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def _same(g, n, off, miss, a: tuple, b: tuple) -> np.ndarray:
    """Pixels a and b (slices of the coarse grid; n planar) hit the same plane of the same geometry (or both miss)."""
    na, nb = n[(slice(None),) + a], n[(slice(None),) + b]
    return (g[a] == g[b]) & (miss[a] | ((_pdot(na, nb) > 1.0 - 1e-6) & (np.abs(off[a] - off[b]) < 1e-5)))


def _trace(rc, origin: np.ndarray, d: tuple, threads: int):
    """Cast rays with direction components d = (dx, dy, dz) (1-D arrays): t, gid, N x 3 normals."""
    rays = np.empty((len(d[0]), 6), dtype=np.float32)
    rays[:, :3] = origin
    for k in range(3):
        rays[:, 3 + k] = d[k]
    hit = rc.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=threads)
    return hit["t_hit"].numpy(), hit["geometry_ids"].numpy(), hit["primitive_normals"].numpy()


def _refine(rc, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray, g: np.ndarray, n: np.ndarray,
            off: np.ndarray, threads: int, last: bool, light: Optional[np.ndarray], normals: bool):
    """Hits on the grid `dirs` (planar 3 x H x W, any strides) from hits t, g, n (planar), off on its
    even rows and columns.

    Returns (t, g, n, off, n_dot_d, n_dot_l) on the finer grid; off only when not `last`, n_dot_d
    and n_dot_l only when `last` (n_dot_l with a light), n (planar) when not last or `normals`.
    """
    h, w = dirs.shape[1:]
    hc, wc = g.shape
    ho, wo = h // 2, w // 2  # odd rows and columns of the fine grid
    miss = g == INVALID_ID
    # a 2x2 cell of the coarse grid is uniform when its four corners hit one plane of one geometry
    c00, c01, c10, c11 = ((slice(0, -1), slice(0, -1)), (slice(0, -1), slice(1, None)),
                          (slice(1, None), slice(0, -1)), (slice(1, None), slice(1, None)))
    top = _same(g, n, off, miss, c00, c01)
    left = _same(g, n, off, miss, c00, c10)
    diag = _same(g, n, off, miss, c00, c11)
    uniform = top & left & diag
    need_cell = np.ones((hc, wc), dtype=bool)
    need_cell[:-1, :-1] = ~uniform
    # in a cell on one geometry whose corners lie on several of its planes (facets of a curved
    # surface), a pixel between two corners on one plane (the top or left edge, or the centre
    # between the top-left and bottom-right corners) takes that plane too, as in a uniform cell
    # (exact on a convex mesh: the segment between two points of a face lies on it); cells with
    # several geometries (silhouettes) are traced whole
    one_geom = (g[c00] == g[c01]) & (g[c00] == g[c10]) & (g[c00] == g[c11])
    need_top = need_cell.copy()
    need_top[:-1, :-1] &= ~(top & one_geom)
    need_left = need_cell.copy()
    need_left[:-1, :-1] &= ~(left & one_geom)
    need_centre = need_cell.copy()
    need_centre[:-1, :-1] &= ~(diag & one_geom)
    need = np.empty((h, w), dtype=bool)
    need[0::2, 0::2] = False  # traced already
    need[0::2, 1::2] = need_top[:, :wo]
    need[1::2, 0::2] = need_left[:ho]
    need[1::2, 1::2] = need_centre[:ho, :wo]

    # the other pixels of a uniform cell take the plane of its traced corner:
    # t = (n . p_corner - n . origin) / (n . d)
    num = off - _pdot(n, origin)
    num[miss] = np.inf
    keep_n = normals or not last
    t_f = np.empty((h, w), dtype=np.float32)
    g_f = np.empty((h, w), dtype=g.dtype)
    n_f = np.empty((3, h, w), dtype=np.float32) if keep_n else None
    off_f = None if last else np.empty((h, w), dtype=np.float32)
    nd_f = np.empty((h, w), dtype=np.float32) if last else None
    nl_f = np.empty((h, w), dtype=np.float32) if last and light is not None else None
    nl_c = None if nl_f is None else _pdot(n, light)
    classes = ((slice(0, None, 2), slice(0, None, 2), slice(None), slice(None)),  # traced corners
               (slice(0, None, 2), slice(1, None, 2), slice(None), slice(0, wo)),
               (slice(1, None, 2), slice(0, None, 2), slice(0, ho), slice(None)),
               (slice(1, None, 2), slice(1, None, 2), slice(0, ho), slice(0, wo)))
    every = slice(None)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, (rows, cols, sr, sc) in enumerate(classes):
            src = (sr, sc)
            ns = n[every, sr, sc]
            nd = _pdot(ns, dirs[every, rows, cols]) if (k or last) else None
            t_f[rows, cols] = t if k == 0 else num[src] / nd
            g_f[rows, cols] = g[src]
            if keep_n:
                n_f[every, rows, cols] = ns
            if off_f is not None:
                off_f[rows, cols] = off[src]
            if last:
                nd_f[rows, cols] = nd
                if nl_f is not None:
                    nl_f[rows, cols] = nl_c[src]
    idx = np.flatnonzero(need)
    if idx.size:
        if dirs[0].flags.c_contiguous:
            d2 = tuple(dirs[k].reshape(-1).take(idx) for k in range(3))
        else:
            d2 = tuple(dirs[k][need] for k in range(3))
        t2, g2, n2 = _trace(rc, origin, d2, threads)
        t_f.reshape(-1)[idx] = t2
        g_f.reshape(-1)[idx] = g2
        if keep_n:
            for k in range(3):
                n_f[k].reshape(-1)[idx] = n2[:, k]
        if off_f is not None or last:
            n2p = n2.T
            if off_f is not None:
                tt = np.where(g2 == INVALID_ID, np.float32(0.0), t2)
                p = tuple(origin[k] + tt * d2[k] for k in range(3))
                off_f.reshape(-1)[idx] = _pdot(n2p, p)
            if last:
                nd_f.reshape(-1)[idx] = _pdot(n2p, d2)
                if nl_f is not None:
                    nl_f.reshape(-1)[idx] = n2 @ light
    return t_f, g_f, n_f, off_f, nd_f, nl_f


def cast_adaptive(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray,
                  threads: int = 1, levels: int = 1, light: Optional[np.ndarray] = None,
                  normals: bool = True, planar: bool = False) -> Hits:
    """Trace a sub-grid of pixels every 2**levels rows and columns, then refine level by level (module doc).

    dirs: H x W x 3 float32 world ray directions, or 3 x H x W with planar=True (faster).
    levels=1: a surface has to be under about 2 pixels to be missed; levels=2: under about 4.
    light: unit vector towards the light; gives Hits.n_dot_l. normals=False: no per-pixel normals
    (Hits.normal None; cheaper when n_dot_d and n_dot_l are all that is needed).
    """
    origin = np.asarray(origin, dtype=np.float32)
    light = None if light is None else np.asarray(light, dtype=np.float32)
    if levels <= 0:
        d = np.moveaxis(dirs, 0, -1) if planar else dirs
        hits = cast_full(rc, origin, np.ascontiguousarray(d, dtype=np.float32), threads, light)
        if not normals:
            hits.normal = None
        return hits
    D = dirs if planar else np.ascontiguousarray(np.moveaxis(dirs, -1, 0), dtype=np.float32)
    step = 2 ** levels
    dc = D[:, ::step, ::step]
    shape = dc.shape[1:]
    t, g, n = _trace(rc, origin, tuple(dc[k].ravel() for k in range(3)), threads)
    t, g = t.reshape(shape), g.reshape(shape)
    n = np.ascontiguousarray(n.T).reshape(3, *shape)
    with np.errstate(invalid="ignore"):
        tt = np.where(g == INVALID_ID, np.float32(0.0), t)
    off = _pdot(n, tuple(origin[k] + tt * dc[k] for k in range(3)))
    nd = nl = None
    for level in range(levels - 1, -1, -1):
        s = 2 ** level
        t, g, n, off, nd, nl = _refine(rc, origin, D[:, ::s, ::s], t, g, n, off, threads, level == 0, light,
                                       normals)
    return Hits(t, g, None if n is None else np.moveaxis(n, 0, -1), nd, nl)
