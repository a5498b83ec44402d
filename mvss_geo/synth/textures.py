"""Procedural materials and shading, evaluated per pixel in each surface's local frame (vectorised).

A MaterialTable holds one row per Open3D geometry id (plus a last row for rays that hit
nothing) and turns ray hits into albedo: the hit point is recovered from the depth and
the ray direction, moved into the surface's local frame (its object's yaw + position) and
fed to the texture of that row. `shade` adds Lambert + ambient lighting.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

FLAT, STRIPES, CHECKER, LABEL, NOISE = range(5)
KIND_NAMES = ("flat", "stripes", "checker", "label", "noise")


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


def value_noise(p: np.ndarray) -> np.ndarray:
    """Smooth 3-D value noise in [0, 1] at points p (N x 3, lattice units), period 32."""
    lat = _lattice()
    fl = np.floor(p)
    f = (p - fl).astype(np.float32)
    f = f * f * (3.0 - 2.0 * f)
    i = fl.astype(np.int32) & 31
    i1 = (i + 1) & 31
    xs = (i[:, 0] * 1024, i1[:, 0] * 1024)
    ys = (i[:, 1] * 32, i1[:, 1] * 32)
    zs = (i[:, 2], i1[:, 2])
    wx = (1.0 - f[:, 0], f[:, 0])
    wy = (1.0 - f[:, 1], f[:, 1])
    wz = (1.0 - f[:, 2], f[:, 2])
    out = np.zeros(len(p), dtype=np.float32)
    for a in (0, 1):
        for b in (0, 1):
            xy = xs[a] + ys[b]
            wxy = wx[a] * wy[b]
            out += wxy * (wz[0] * lat.take(xy + zs[0]) + wz[1] * lat.take(xy + zs[1]))
    return out


def put_rows(out: np.ndarray, idx: np.ndarray, rows: np.ndarray) -> None:
    """out[idx] = rows for C-contiguous N x 3 float32 arrays (as one 12-byte record per row: 3x faster)."""
    rec = np.dtype((np.void, out.itemsize * out.shape[1]))
    np.put(out.view(rec).reshape(-1), idx, np.ascontiguousarray(rows, dtype=out.dtype).view(rec).reshape(-1))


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
        #: row -> (x0, y0, 1 / texel size, H x W x 3 image) of surfaces baked by `bake`
        self.baked: dict[int, tuple] = {}

    def local_points(self, g: np.ndarray, p_world: np.ndarray) -> np.ndarray:
        """World hit points (N x 3) of rows g (N,) -> points in each row's local frame."""
        q = p_world - self.origin.take(g, axis=0)
        c, s = self.cos.take(g), self.sin.take(g)
        return np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)

    def pattern(self, k: int, gi: np.ndarray, loc: np.ndarray) -> np.ndarray:
        """Colours (N x 3) of texture kind k on rows gi at local points loc (N x 3)."""
        inv_scale = self.inv_scale.take(gi)
        s = loc * inv_scale[:, None]
        c3_mask = None
        if k == STRIPES:
            w = ((np.einsum("ij,ij->i", s, self.axis.take(gi, axis=0)) % 1.0) < 0.5).astype(np.float32)
        elif k == CHECKER:
            w = (np.floor(s).astype(np.int64).sum(axis=1) & 1).astype(np.float32)
        elif k == NOISE:
            n = 0.65 * value_noise(s) + 0.35 * value_noise(2.0 * s + 7.0)
            w = np.clip((n - 0.3) * 2.5, 0.0, 1.0)
        elif k == LABEL:  # a band of colour c2 along `axis` with lines of "print" in c3
            a = np.einsum("ij,ij->i", loc, self.axis.take(gi, axis=0))
            band = self.band.take(gi, axis=0)
            in_band = (a >= band[:, 0]) & (a <= band[:, 1])
            w = in_band.astype(np.float32)
            c3_mask = in_band & ((a * inv_scale * 3.0) % 1.0 < 0.4)  # lines of print ...
            lines = np.flatnonzero(c3_mask)
            c3_mask[lines] = value_noise(s.take(lines, axis=0) * 4.0) > 0.55  # ... broken into words
        else:
            return self.c1.take(gi, axis=0)
        c1 = self.c1.take(gi, axis=0)
        col = c1 + (self.c2.take(gi, axis=0) - c1) * w[:, None]
        if c3_mask is not None:
            col[c3_mask] = self.c3[gi[c3_mask]]
        return col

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
        gi = np.full(len(pts), row, dtype=np.int64)
        img = self.pattern(int(self.kind[row]), gi, self.local_points(gi, pts)).reshape(len(ys), len(xs), 3)
        self.baked[row] = (np.float32(x_range[0]), np.float32(y_range[0]), np.float32(1.0 / res_m), img)

    def albedo(self, g: np.ndarray, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Albedo (N x 3 float32, 0..1) of hits on rows g with ray origin (3,), directions N x 3, distance t (N,)."""
        out = self.c1.take(g, axis=0)
        for row, (x0, y0, inv_res, img) in self.baked.items():
            idx = np.flatnonzero(g == row)
            if idx.size == 0:
                continue
            ti, di = t.take(idx), dirs.take(idx, axis=0)
            ix = ((origin[0] - x0 + ti * di[:, 0]) * inv_res).astype(np.int32)
            iy = ((origin[1] - y0 + ti * di[:, 1]) * inv_res).astype(np.int32)
            np.clip(ix, 0, img.shape[1] - 1, out=ix)
            np.clip(iy, 0, img.shape[0] - 1, out=iy)
            put_rows(out, idx, img.reshape(-1, 3).take(iy * img.shape[1] + ix, axis=0))
        if not self._procedural:
            return out
        kind = self._kind_unbaked.take(g)
        for k in self._procedural:
            idx = np.flatnonzero(kind == k)
            if idx.size == 0:
                continue
            gi = g.take(idx)
            p = origin + t.take(idx)[:, None] * dirs.take(idx, axis=0)
            put_rows(out, idx, self.pattern(k, gi, self.local_points(gi, p)))
        return out

    @property
    def _kind_unbaked(self) -> np.ndarray:
        kind = self.kind.copy()
        kind[list(self.baked)] = FLAT
        return kind

    @property
    def _procedural(self) -> list[int]:
        """Texture kinds evaluated per pixel (rows not baked)."""
        return sorted(set(int(k) for k in self._kind_unbaked) - {FLAT})


def shade(albedo: np.ndarray, normals: np.ndarray, n_dot_d: np.ndarray, dir_norm: np.ndarray,
          light_dir: np.ndarray, ambient: float, light_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lambert + ambient. Normals are flipped to face the camera (thin shells are two-sided).

    Args:
        albedo, normals: N x 3; n_dot_d: (N,) normal . ray direction; dir_norm: (N,) ray direction lengths.
        light_dir: unit vector towards the light (world).
    Returns:
        (N x 3 linear colour, (N,) cosine of the incidence angle between ray and surface).
    """
    ndl = normals @ light_dir.astype(np.float32)
    ndl[n_dot_d > 0] *= -1.0
    intensity = np.maximum(ndl, 0.0)
    intensity *= 1.0 - ambient
    intensity += ambient
    cos_inc = np.abs(n_dot_d) / dir_norm
    albedo *= intensity[:, None]
    albedo *= light_rgb.astype(np.float32)
    return albedo, cos_inc
