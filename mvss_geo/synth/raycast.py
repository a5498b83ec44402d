"""Ray casting of a full image, optionally adaptive (casts about a third of the rays, same result).

Adaptive casting traces every other pixel of every other row first. A 2x2 cell whose four
corner rays hit the same plane of the same geometry (same normal and plane offset; in
practice one triangle or two coplanar ones) takes the ray/plane intersection for its
other pixels, which is exact for that plane; all pixels of the other cells are traced.
The one difference from a full trace: a surface smaller than about 2 pixels that
falls entirely between four corner rays on one plane is missed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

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
    return np.repeat(np.repeat(a, 2, axis=0), 2, axis=1)[:h, :w]


def cast_adaptive(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray,
                  threads: int = 1) -> Hits:
    """Trace the even-row, even-column pixels, then only the cells that are not one plane (see module doc)."""
    h, w = dirs.shape[:2]
    dc = np.ascontiguousarray(dirs[::2, ::2])
    hc, wc = dc.shape[:2]
    tc, gc, nc = _cast(rc, origin, dc.reshape(-1, 3), threads)
    tc, gc, nc = tc.reshape(hc, wc), gc.reshape(hc, wc), nc.reshape(hc, wc, 3)
    miss = gc == INVALID_ID
    with np.errstate(invalid="ignore"):
        p = origin + np.where(miss, 0.0, tc)[..., None] * dc
    off = np.einsum("ijk,ijk->ij", nc, p)  # plane offset n . p of each corner hit

    def same(a: tuple, b: tuple) -> np.ndarray:
        return (gc[a] == gc[b]) & (miss[a] | ((np.einsum("ijk,ijk->ij", nc[a], nc[b]) > 1.0 - 1e-6)
                                               & (np.abs(off[a] - off[b]) < 1e-5)))

    c00 = (slice(0, -1), slice(0, -1))
    uniform = same(c00, (slice(0, -1), slice(1, None))) & same(c00, (slice(1, None), slice(0, -1))) \
        & same(c00, (slice(1, None), slice(1, None)))
    need_cell = np.ones((hc, wc), dtype=bool)
    need_cell[:-1, :-1] = ~uniform
    need = _expand(need_cell, h, w)
    need[::2, ::2] = False  # corner pixels are traced already

    g = _expand(gc, h, w)
    n = _expand(nc, h, w)
    offs = _expand(off, h, w)
    nd = np.einsum("ijk,ijk->ij", n, dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offs - n @ origin.astype(np.float32)) / nd
    t[g == INVALID_ID] = np.inf
    t[::2, ::2] = tc
    idx = np.flatnonzero(need)
    if idx.size:
        d2 = dirs.reshape(-1, 3).take(idx, axis=0)
        t2, g2, n2 = _cast(rc, origin, d2, threads)
        t.reshape(-1)[idx] = t2
        g.reshape(-1)[idx] = g2
        n.reshape(-1, 3)[idx] = n2
        nd.reshape(-1)[idx] = np.einsum("ij,ij->i", n2, d2)
    return Hits(t.astype(np.float32, copy=False), g, n, nd)
