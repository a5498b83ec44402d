"""Procedural materials and shading, evaluated per pixel in each surface's local frame (vectorised).

A MaterialTable holds one row per Open3D geometry id (plus a last row for rays that hit
nothing) and turns ray hits into albedo: the hit point is recovered from the depth and
the ray direction, moved into the surface's local frame (its object's yaw + position) and
fed to the texture of that row. `shade` adds Lambert + ambient lighting.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import cv2
import numpy as np

FLAT, STRIPES, CHECKER, LABEL, NOISE = range(5)


@dataclass
class Material:
    """Texture of one surface. c1 base colour, c2 pattern colour, c3 print colour (RGB 0..1).

    scale: pattern period in metres; axis: local direction of stripes / of the label band;
    band: (lo, hi) extent of the label band along `axis` (local metres).
    """

    kind: int = FLAT
    c1: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    c2: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    c3: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 0.02
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    band: tuple[float, float] = (0.0, 0.0)


@lru_cache(maxsize=1)
def _lattice() -> np.ndarray:
    """32^3 random lattice values of the value noise (fixed, the same for every scene)."""
    return np.random.default_rng(20260613).random(32 ** 3).astype(np.float32)


@lru_cache(maxsize=1)
def _lattice_cells() -> np.ndarray:
    """The 8 corner values of every lattice cell (x, y, z) as one 32-byte record (index x*1024 + y*32 + z;
    corner order dx, dy, dz): one gather per point instead of eight."""
    lat = _lattice().reshape(32, 32, 32)
    i = np.arange(32)
    corners = [lat[np.ix_((i + dx) & 31, (i + dy) & 31, (i + dz) & 31)] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    cells = np.ascontiguousarray(np.stack(corners, axis=-1).reshape(-1, 8), dtype=np.float32)
    return cells.view(np.dtype((np.void, 32))).reshape(-1)


def value_noise(p: np.ndarray) -> np.ndarray:
    """Smooth 3-D value noise in [0, 1] at points p (N x 3 float32, lattice units), period 32.

    Trilinear interpolation of the lattice with smoothstep weights (per coordinate column: 1-D
    operations, no broadcasting over short rows).
    """
    p = np.asarray(p, dtype=np.float32)
    weights = []
    cell = None
    for k, shift in ((0, 10), (1, 5), (2, 0)):
        x = p[:, k]
        fl = np.floor(x)
        f = x - fl
        f2 = f * f
        f *= -2.0
        f += 3.0
        f *= f2  # smoothstep f^2 (3 - 2 f)
        weights.append(f)
        i = fl.astype(np.int32)
        i &= 31
        if shift:
            i <<= shift
        cell = i if cell is None else np.add(cell, i, out=cell)
    c = _lattice_cells().take(cell).view(np.float32).reshape(-1, 8)  # corners (dx, dy, dz)
    fx, fy, fz = weights
    zs = []
    for j in range(4):
        v = c[:, 2 * j + 1] - c[:, 2 * j]
        v *= fz
        v += c[:, 2 * j]
        zs.append(v)
    ys = []
    for j in range(2):
        v = zs[2 * j + 1] - zs[2 * j]
        v *= fy
        v += zs[2 * j]
        ys.append(v)
    out = ys[1] - ys[0]
    out *= fx
    out += ys[0]
    return out


_ROW = np.dtype((np.void, 12))


def _rows(a: np.ndarray) -> np.ndarray:
    """C-contiguous N x 3 float32 -> (N,) records of 12 bytes (row gathers and scatters 1.5-3x faster)."""
    return a.view(_ROW).reshape(-1)


def take_rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """a[idx] for a C-contiguous N x 3 float32 array (record gather)."""
    return _rows(a).take(idx).view(np.float32).reshape(-1, 3)


class MaterialTable:
    """Per-geometry-id materials and local frames, as arrays for vectorised lookup.

    Args:
        materials: one Material per geometry id, then one for "no hit" (background).
        frames: per row (origin xyz, yaw): the local frame of the surface in the world.
    """

    def __init__(self, materials: list[Material], frames: list[tuple[np.ndarray, float]]):
        self.kind = np.array([m.kind for m in materials], dtype=np.int8)
        self.c1 = np.array([m.c1 for m in materials], dtype=np.float32)
        self.c2 = np.array([m.c2 for m in materials], dtype=np.float32)
        self.c3 = np.array([m.c3 for m in materials], dtype=np.float32)
        self.inv_scale = np.array([1.0 / m.scale for m in materials], dtype=np.float32)
        self.axis = np.array([m.axis for m in materials], dtype=np.float32)
        self.band = np.array([m.band for m in materials], dtype=np.float32)
        self.origin = np.array([o for o, _ in frames], dtype=np.float32)
        self.cos = np.array([np.cos(y) for _, y in frames], dtype=np.float32)
        self.sin = np.array([np.sin(y) for _, y in frames], dtype=np.float32)
        #: row -> (x0, y0, 1 / texel size, H x W x 3 image) of surfaces baked by `bake`, and their height
        self.baked: dict[int, tuple] = {}
        self.baked_z: dict[int, float] = {}

    def local(self, row: int, p_world: np.ndarray) -> np.ndarray:
        """World points (N x 3) on surface `row` -> points in its local frame (N x 3)."""
        q = p_world - self.origin[row]
        c, s = self.cos[row], self.sin[row]
        loc = np.empty_like(q)
        np.multiply(q[:, 0], c, out=loc[:, 0])
        loc[:, 0] += s * q[:, 1]
        np.multiply(q[:, 1], c, out=loc[:, 1])
        loc[:, 1] -= s * q[:, 0]
        loc[:, 2] = q[:, 2]
        return loc

    def _local_from_rays(self, row: int, origin: np.ndarray, t: np.ndarray, d: list) -> np.ndarray:
        """Local points (N x 3) of surface `row` hit at origin + t d (d: dx, dy, dz arrays):
        the ray origin and directions are rotated into the local frame, then t times the direction."""
        c, s = self.cos[row], self.sin[row]
        q = origin - self.origin[row]
        loc = np.empty((len(t), 3), dtype=np.float32)
        for k, (ax, bx, base) in enumerate(((c, s, c * q[0] + s * q[1]), (-s, c, -s * q[0] + c * q[1]))):
            v = d[0] * ax
            v += d[1] * bx
            v *= t
            v += base
            loc[:, k] = v
        v = d[2] * t
        v += q[2]
        loc[:, 2] = v
        return loc

    def row_colours(self, row: int, loc: np.ndarray, out: Optional[np.ndarray] = None) -> np.ndarray:
        """Colours (N x 3) of the texture of surface `row` at local points loc (N x 3), into `out` if given."""
        k = int(self.kind[row])
        c1 = self.c1[row]
        if out is None:
            out = np.empty(loc.shape, dtype=np.float32)
        if k == FLAT:
            out[:] = c1
            return out
        inv_scale = self.inv_scale[row]
        s = loc * inv_scale
        c3_mask = None
        if k == STRIPES:
            w = ((s @ self.axis[row]) % 1.0 < 0.5).astype(np.float32)
        elif k == CHECKER:
            w = (np.floor(s).astype(np.int64).sum(axis=1) & 1).astype(np.float32)
        elif k == NOISE:
            n = 0.65 * value_noise(s) + 0.35 * value_noise(2.0 * s + 7.0)
            w = np.clip((n - 0.3) * 2.5, 0.0, 1.0)
        elif k == LABEL:  # a band of colour c2 along `axis` with lines of "print" in c3
            a = loc @ self.axis[row]
            lo, hi = self.band[row]
            in_band = (a >= lo) & (a <= hi)
            w = in_band.astype(np.float32)
            c3_mask = in_band & ((a * inv_scale * 3.0) % 1.0 < 0.4)  # lines of print ...
            lines = np.flatnonzero(c3_mask)
            c3_mask[lines] = value_noise(s.take(lines, axis=0) * 4.0) > 0.55  # ... broken into words
        else:
            raise ValueError(f"unknown texture kind {k}")
        dc = self.c2[row] - c1
        for ch in range(3):  # c1 + (c2 - c1) w, per channel
            np.multiply(w, dc[ch], out=out[:, ch])
            out[:, ch] += c1[ch]
        if c3_mask is not None:
            out[c3_mask] = self.c3[row]
        return out

    def scale_colours(self, factor: np.ndarray, rows) -> None:
        """Multiply the colours of `rows` (and their baked images) by `factor` (3,), e.g. light colour x 255."""
        rows = np.asarray(rows, dtype=np.int64)
        f = np.asarray(factor, dtype=np.float32)
        for c in (self.c1, self.c2, self.c3):
            c[rows] *= f
        for row in rows.tolist():
            if row in self.baked:
                self.baked[row][3][...] *= f

    def bake(self, row: int, x_range: tuple[float, float], y_range: tuple[float, float], z: float,
             res_m: float) -> None:
        """Precompute the texture of a horizontal surface (table, floor) as an image of res_m texels.

        Hits on that row then look the image up (nearest texel, clamped at the border)
        instead of evaluating the pattern per pixel.
        """
        xs = np.arange(x_range[0], x_range[1], res_m, dtype=np.float32) + res_m / 2
        ys = np.arange(y_range[0], y_range[1], res_m, dtype=np.float32) + res_m / 2
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z, np.float32)], axis=1)
        img = np.ascontiguousarray(self.row_colours(row, self.local(row, pts)), dtype=np.float32)
        self.baked[row] = (np.float32(x_range[0]), np.float32(y_range[0]), np.float32(1.0 / res_m),
                           img.reshape(len(ys), len(xs), 3))
        self.baked_z[row] = float(z)

    def albedo(self, g: np.ndarray, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray,
               planar: bool = False, camera: Optional[tuple] = None) -> np.ndarray:
        """Albedo (N x 3 float32) of hits on rows g with ray origin (3,), directions N x 3 (or 3 x N
        with planar=True), distance t (N,).

        0..1, or times the factors given to scale_colours. camera: (M, width, height) with M the 3x3
        matrix from pixel (u, v, 1) to ray direction, for an image of N = width x height pixels: then
        the first baked surface (the table) is looked up for the whole image at once by a perspective
        warp of its image (OpenCV, nearest texel) instead of per hit point.
        """
        d = np.asarray(dirs, dtype=np.float32)
        d = d.reshape(3, -1) if planar else d.reshape(-1, 3).T
        rows = self._procedural_rows
        baked = dict(self.baked)
        warped = None
        if camera is not None and baked:
            warped = next(iter(baked))
            out = self._warp_baked(warped, origin, *camera).reshape(-1, 3)
            del baked[warped]
        elif not rows:
            out = take_rows(self.c1, g)
        else:
            # the baked and the grouped pixels below are all pixels
            out = np.empty((len(g), 3), dtype=np.float32)
        for row, (x0, y0, inv_res, img) in baked.items():
            idx = np.flatnonzero(g == row)
            if idx.size == 0:
                continue
            ti = t.take(idx)
            ix = ((origin[0] - x0 + ti * d[0].take(idx)) * inv_res).astype(np.int32)
            iy = ((origin[1] - y0 + ti * d[1].take(idx)) * inv_res).astype(np.int32)
            np.clip(ix, 0, img.shape[1] - 1, out=ix)
            np.clip(iy, 0, img.shape[0] - 1, out=iy)
            iy *= img.shape[1]
            iy += ix
            np.put(_rows(out), idx, _rows(img.reshape(-1, 3)).take(iy))
        if warped is not None and not rows:
            sel = np.flatnonzero(self._not_baked.take(g))
            np.put(_rows(out), sel, _rows(self.c1).take(g.take(sel)))
            return out
        if not rows:
            return out
        # the other pixels grouped by surface (stable radix sort of small ids): one pass per surface,
        # flat colours filled, textures evaluated
        sel = np.flatnonzero(self._not_baked.take(g))
        gs = g.take(sel).astype(np.uint8 if len(self.kind) <= 256 else np.uint16)
        order = np.argsort(gs, kind="stable")
        sel = sel.take(order)
        bounds = np.concatenate(([0], np.cumsum(np.bincount(gs, minlength=len(self.kind)))))
        col = np.empty((len(sel), 3), dtype=np.float32)
        procedural = set(rows)
        for row in np.flatnonzero(bounds[1:] > bounds[:-1]).tolist():
            a, b = int(bounds[row]), int(bounds[row + 1])
            if row in procedural:
                si = sel[a:b]
                loc = self._local_from_rays(row, origin, t.take(si), [d[k].take(si) for k in range(3)])
                self.row_colours(row, loc, out=col[a:b])
            else:
                col[a:b] = self.c1[row]
        np.put(_rows(out), sel, _rows(col))
        return out

    def _warp_baked(self, row: int, origin: np.ndarray, M: np.ndarray, width: int, height: int) -> np.ndarray:
        """height x width x 3 texels of baked horizontal surface `row` seen through every pixel.

        The pixel -> texel map of a plane z = z0 is a homography: the ray o + t M (u, v, 1) meets it
        at x = (o_x m_z + (z0 - o_z) m_x) . (u, v, 1) / m_z . (u, v, 1) (m_x, m_y, m_z: rows of M),
        likewise y; texel (x - x0) / res, the same nearest texel as the per-hit lookup (OpenCV rounds,
        hence the half texel), clamped at the border.
        """
        x0, y0, inv_res, img = self.baked[row]
        o = np.asarray(origin, dtype=np.float64)
        M = np.asarray(M, dtype=np.float64)
        dz = self.baked_z[row] - o[2]
        inv = float(inv_res)
        H = np.stack([inv * (o[0] * M[2] + dz * M[0]) - (float(x0) * inv + 0.5) * M[2],
                      inv * (o[1] * M[2] + dz * M[1]) - (float(y0) * inv + 0.5) * M[2],
                      M[2]])
        return cv2.warpPerspective(img, H, (width, height), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE)

    @property
    def _not_baked(self) -> np.ndarray:
        not_baked = np.ones(len(self.kind), dtype=bool)
        not_baked[list(self.baked)] = False
        return not_baked

    @property
    def _is_procedural(self) -> np.ndarray:
        """Per row: textured and not baked (evaluated per pixel)."""
        proc = self.kind != FLAT
        proc[list(self.baked)] = False
        return proc

    @property
    def _procedural_rows(self) -> list[int]:
        return np.flatnonzero(self._is_procedural).tolist()


def lambert(n_dot_l: np.ndarray, n_dot_d: np.ndarray, ambient: float) -> np.ndarray:
    """Lambert + ambient intensity, in place on n_dot_l (normal . light direction, any shape).

    Normals are flipped to face the camera (thin shells are two-sided): where n_dot_d
    (normal . ray direction) > 0 the sign of n_dot_l is flipped.
    """
    np.negative(n_dot_l, out=n_dot_l, where=n_dot_d > 0)
    np.maximum(n_dot_l, 0.0, out=n_dot_l)
    n_dot_l *= np.float32(1.0 - ambient)
    n_dot_l += np.float32(ambient)
    return n_dot_l
