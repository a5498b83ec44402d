"""Contact layout of the clutter domain: objects that touch, lean, stack two high and fill a tray.

No physics engine. A height field of the clutter area (cells of CELL_M) holds the top of everything
placed so far; an object in a given orientation has height maps of its underside and its top
(vertical rays through its meshes, Open3D RaycastingScene) on the same cell grid, its origin on a
cell corner. With them:

- *drop*: the object rests where its underside first meets the height field (table, tray floor,
  an earlier object's top face), GAP_M above it;
- *slide*: an object resting on the table or the tray floor steps towards a neighbour or a wall
  and stops before it would have to rise; it is then moved on (`snug`) until its exact meshes come
  CONTACT_GAP_M from what is placed: it touches;
- *lean*: a book or plate standing on its edge tilts about that edge towards a neighbour until it
  would meet it;
- *stack*: a drop onto an earlier object is kept when a quarter of the underside rests on top
  faces and its centre lies over them, at most two high (`Placed.level` 2).

In every column an object lies above everything placed before it, so no two objects
interpenetrate: the underside and top maps are each widened by one cell (minimum / maximum
filter), which keeps a gap of up to three cells sideways and GAP_M vertically between the true
surfaces. A slid object then closes that gap to CONTACT_GAP_M by distances between the meshes
(sampled surfaces of both sides against the other's triangles), so touching objects show no slot
a depth camera could see (the tests check that no two surfaces come within 0.2 mm). Every
random choice comes from the scene's generator, so a seed gives the same layout.
"""
from __future__ import annotations

import copy
import logging
from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np
import open3d as o3d

from mvss_geo.synth.config import SynthConfig
from mvss_geo.synth.shapes import BUILDERS, Part

log = logging.getLogger(__name__)

#: height-field cell (m)
CELL_M = 0.001
#: vertical clearance between an object's underside and what it rests on (m)
GAP_M = 0.0005
#: gap left between the meshes of an object slid into contact and what it meets (m)
CONTACT_GAP_M = 0.0005
#: spacing of the surface samples that measure that gap: every surface point lies within CONTACT_GAP_M
#: of a sample (0.71 x the spacing at most), so surfaces whose samples keep that gap cannot cross
SNUG_SAMPLE_M = 0.0007
#: how far beyond the slide's last free cell the snug search reaches (cells: the maps' widening and a step)
SNUG_REACH_CELLS = 3.5
#: underside cells within this of the supporting surface count as resting on it (m)
CONTACT_TOL_M = 0.003
#: share of the underside that must rest on top faces for a stacked object to stay
SUPPORT_SHARE = 0.25
#: stacked at most this high (1: on the table or leaning, 2: on an object or in the tray)
MAX_LEVEL = 2
#: families that lie flat on the table, and that stand on an edge to lean on a neighbour
FLAT_FAMILIES = ("book", "plate")
#: tilts tried for a leaning object (degrees from upright; refined by bisection)
LEAN_DEG = np.arange(5.0, 46.0, 5.0)
#: height-map value of cells without a surface (+EMPTY under the underside, -EMPTY on top)
EMPTY = 10.0
G = o3d.geometry.TriangleMesh


@dataclass
class Placed:
    """An object of the layout: parts in its local frame (z up, yaw and position applied by the scene)."""

    family: str
    parts: list[Part]
    position: np.ndarray       # (3,) world position of the local origin
    yaw: float
    level: int                 # 1: on the table or leaning, 2: on an object or in the tray
    mode: str                  # "tray", "flat", "packed", "stack", "lean", "touch", "free"
    support: tuple[int, ...] = field(default=())   # indices of objects it rests or leans on


@dataclass
class _Maps:
    """Height maps of one orientation of an object on a (2m x 2m)-cell grid centred on its origin."""

    m: int
    bottom: np.ndarray         # underside height above the origin (EMPTY where there is no surface)
    valid: np.ndarray          # cells with a surface
    centre: tuple[float, float]  # mean cell (row, col) of the underside, relative to the origin cell
    shape: "Shape"
    R: np.ndarray
    box: tuple[slice, slice]   # the cells that can hold a surface
    above: float               # a height above the parts (start of the downward rays)
    _top: Optional[np.ndarray] = None

    @property
    def top(self) -> np.ndarray:
        """Top height above the origin (-EMPTY where there is no surface), cast on first use."""
        if self._top is None:
            t = self.shape._cast(self.R, self.m, self.box, up=False, level=self.above)
            top = np.full((2 * self.m, 2 * self.m), -EMPTY, np.float32)
            top[self.box] = np.where(np.isfinite(t), self.above - t, -EMPTY)
            rows, cols, z = self.shape.rim_cells(self.R, self.m)
            np.maximum.at(top, (rows, cols), z)
            self._top = cv2.dilate(top, np.ones((3, 3), np.uint8))
        return self._top


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _transformed(parts: list[Part], R: np.ndarray) -> list[Part]:
    """Copies of `parts` rotated by R about the origin."""
    return [(copy.deepcopy(mesh).rotate(R, center=(0, 0, 0)), role) for mesh, role in parts]


def _vertices(parts: list[Part]) -> np.ndarray:
    return np.concatenate([np.asarray(m.vertices) for m, _ in parts])


def surface_samples(mesh: o3d.geometry.TriangleMesh, spacing: float) -> np.ndarray:
    """Points on every triangle of `mesh`, deterministic: a grid along the two edges at the triangle's
    squarest corner (at most `spacing` apart along each), plus points along the third edge; about
    area / spacing^2 points per triangle however thin it is."""
    v, tri = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    p = v[tri]                                                   # (T, 3 corners, 3)
    e1, e2 = np.roll(p, -1, axis=1) - p, np.roll(p, -2, axis=1) - p   # the two edges at each corner
    sin = np.linalg.norm(np.cross(e1, e2), axis=2) / np.maximum(
        np.linalg.norm(e1, axis=2) * np.linalg.norm(e2, axis=2), 1e-12)
    k = np.argmax(sin, axis=1)
    rows = np.arange(len(tri))
    a, ab, ac = p[rows, k], e1[rows, k], e2[rows, k]
    nb = np.ceil(np.linalg.norm(ab, axis=1) / spacing).astype(int) + 1
    nc = np.ceil(np.linalg.norm(ac, axis=1) / spacing).astype(int) + 1
    nbc = np.ceil(np.linalg.norm(ac - ab, axis=1) / spacing).astype(int) + 1
    out = [np.zeros((0, 3))]
    for key in np.unique(np.stack([nb, nc], axis=1), axis=0):   # one grid per pair of subdivision counts
        i, j = np.meshgrid(np.arange(key[0] + 1) / key[0], np.arange(key[1] + 1) / key[1])
        sel = i + j <= 1 + 1e-9
        u, w = i[sel], j[sel]
        m = (nb == key[0]) & (nc == key[1])
        out.append((a[m, None] + u[None, :, None] * ab[m, None] + w[None, :, None] * ac[m, None]).reshape(-1, 3))
    for n in np.unique(nbc):                                     # the edge opposite the corner
        m = nbc == n
        t = np.arange(n + 1) / n
        b = a[m] + ab[m]
        out.append((b[:, None] + t[None, :, None] * (ac[m] - ab[m])[:, None]).reshape(-1, 3))
    return np.concatenate(out)


def _open_edge_points(mesh: o3d.geometry.TriangleMesh, spacing: float) -> np.ndarray:
    """Points at most `spacing` apart along the edges of `mesh` that belong to one triangle only (the rim
    of an open surface); none for a closed mesh."""
    tri = np.asarray(mesh.triangles)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    unique, count = np.unique(edges, axis=0, return_counts=True)
    rim = unique[count == 1]
    if not len(rim):
        return np.zeros((0, 3))
    v = np.asarray(mesh.vertices)
    a, b = v[rim[:, 0]], v[rim[:, 1]]
    n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / spacing)) + 1
    t = np.linspace(0.0, 1.0, n)
    return (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)


class Shape:
    """An object's parts with a ray-casting scene of them, built once: height maps in any orientation."""

    def __init__(self, parts: list[Part]):
        self.parts = parts
        self.vertices = _vertices(parts)
        self._rc = o3d.t.geometry.RaycastingScene()
        for mesh, _ in parts:
            self._rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self._samples: Optional[np.ndarray] = None
        self.rims = np.concatenate([_open_edge_points(m, CELL_M / 2) for m, _ in parts])

    def samples(self) -> np.ndarray:
        """Surface points of the parts (local frame, SNUG_SAMPLE_M apart), made on first use."""
        if self._samples is None:
            self._samples = np.concatenate([surface_samples(m, SNUG_SAMPLE_M) for m, _ in self.parts])
        return self._samples

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of points in the local frame to the parts' triangles."""
        return self._rc.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()

    def maps(self, R: np.ndarray) -> "_Maps":
        """Height maps of the parts rotated by R (cell centres at (k + 1/2) CELL_M); the top map is cast
        when first asked for. The vertical rays are turned into the parts' frame instead of turning the meshes."""
        v = self.vertices @ R.T
        m = int(np.ceil(np.abs(v[:, :2]).max() / CELL_M)) + 3
        # only the cells over the parts' bounding box (plus one) can be hit
        c0, c1 = (np.floor(v[:, :2].min(axis=0) / CELL_M).astype(int) + m - 1,
                  np.ceil(v[:, :2].max(axis=0) / CELL_M).astype(int) + m + 1)
        c0, c1 = np.maximum(c0, 0), np.minimum(c1, 2 * m)
        box = (slice(c0[1], c1[1]), slice(c0[0], c1[0]))       # (rows = y, cols = x)
        t = self._cast(R, m, box, up=True, level=float(v[:, 2].min()) - 1.0)
        hit = np.zeros((2 * m, 2 * m), bool)
        hit[box] = np.isfinite(t)
        bottom = np.full((2 * m, 2 * m), EMPTY, np.float32)
        bottom[box] = np.where(np.isfinite(t), float(v[:, 2].min()) - 1.0 + t, EMPTY)
        rows, cols, z = self.rim_cells(R, m)
        hit[rows, cols] = True
        np.minimum.at(bottom, (rows, cols), z)
        bottom = cv2.erode(bottom, np.ones((3, 3), np.uint8))
        rows, cols = np.nonzero(hit)
        return _Maps(m, bottom, bottom < EMPTY / 2, (float(rows.mean()) - m + 0.5, float(cols.mean()) - m + 0.5),
                     self, R, box, float(v[:, 2].max()) + 1.0)

    def rim_cells(self, R: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, height) of the open edges' points rotated by R on the (2m x 2m) map. A wall with no
        thickness (an open mug's) stands under its rim, and vertical rays pass beside it: its cells get
        the rim's height."""
        p = self.rims @ R.T
        cols = np.floor(p[:, 0] / CELL_M).astype(int) + m
        rows = np.floor(p[:, 1] / CELL_M).astype(int) + m
        keep = (rows >= 0) & (rows < 2 * m) & (cols >= 0) & (cols < 2 * m)
        return rows[keep], cols[keep], p[keep, 2].astype(np.float32)

    def _cast(self, R: np.ndarray, m: int, box: tuple[slice, slice], up: bool, level: float) -> np.ndarray:
        """Distances along vertical rays from height `level` (upwards or downwards) through the cells of `box`."""
        k = ((np.arange(-m, m) + 0.5) * CELL_M).astype(np.float32)
        ky, kx = k[box[0]], k[box[1]]
        origins = np.empty((len(ky) * len(kx), 3), np.float32)
        origins[:, 0] = np.tile(kx, len(ky))                    # x along columns
        origins[:, 1] = np.repeat(ky, len(kx))                  # y along rows
        origins[:, 2] = level
        rays = np.empty((len(origins), 6), np.float32)
        rays[:, :3] = origins @ R.astype(np.float32)             # R^T @ origin, row-wise
        rays[:, 3:] = (1.0 if up else -1.0) * R[2].astype(np.float32)   # R^T @ (0, 0, +-1)
        return self._rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(len(ky), len(kx))


class HeightField:
    """Top surface of everything placed so far over the clutter area, and which object it belongs to."""

    def __init__(self, half_extent: tuple[float, float], margin: float = 0.4):
        self.gx, self.gy = half_extent[0] + margin, half_extent[1] + margin
        self.nx, self.ny = int(np.ceil(2 * self.gx / CELL_M)), int(np.ceil(2 * self.gy / CELL_M))
        self.top = np.full((self.ny, self.nx), -EMPTY, np.float32)
        self.owner = np.full((self.ny, self.nx), -1, np.int32)

    def node(self, xy: np.ndarray) -> tuple[int, int]:
        return int(round((xy[1] + self.gy) / CELL_M)), int(round((xy[0] + self.gx) / CELL_M))

    def xy(self, node: tuple[int, int]) -> np.ndarray:
        return np.array([node[1] * CELL_M - self.gx, node[0] * CELL_M - self.gy])

    def fits(self, maps: _Maps, node: tuple[int, int]) -> bool:
        i, j = node
        return maps.m <= i <= self.ny - maps.m and maps.m <= j <= self.nx - maps.m

    def _window(self, a: np.ndarray, maps: _Maps, node: tuple[int, int]) -> np.ndarray:
        i, j = node
        return a[i - maps.m:i + maps.m, j - maps.m:j + maps.m]

    def clearance(self, maps: _Maps, node: tuple[int, int]) -> float:
        """Lowest origin height at which the object clears everything placed (plus GAP_M)."""
        region = self._window(self.top, maps, node)
        return float((region - maps.bottom)[maps.valid].max()) + GAP_M

    def rest(self, maps: _Maps, node: tuple[int, int], lift: float) -> float:
        """Origin height of the object dropped at `node`: on what is below, or on the table at `lift`."""
        return max(lift, self.clearance(maps, node))

    def support(self, maps: _Maps, node: tuple[int, int], z: float) -> tuple[float, bool, np.ndarray]:
        """(share of the underside resting on objects, centre over them, the objects) for an object at z."""
        region = self._window(self.top, maps, node)
        owner = self._window(self.owner, maps, node)
        contact = maps.valid & (region - maps.bottom + GAP_M >= z - CONTACT_TOL_M) & (owner >= 0)
        if not contact.any():
            return 0.0, False, np.zeros(0, int)
        rows, cols = np.nonzero(contact)
        ci, cj = maps.centre[0] + maps.m, maps.centre[1] + maps.m
        centred = rows.min() <= ci <= rows.max() and cols.min() <= cj <= cols.max()
        return float(contact.sum() / maps.valid.sum()), bool(centred), np.unique(owner[contact])

    def add(self, maps: _Maps, node: tuple[int, int], z: float, index: int) -> None:
        region = self._window(self.top, maps, node)
        owner = self._window(self.owner, maps, node)
        new = maps.top + z
        higher = new > region
        region[higher] = new[higher]
        owner[higher] = index


def tray(rng: np.random.Generator) -> list[Part]:
    """An open tray or box: a floor and four walls, inner size 18-28 x 13-20 cm, 3.5-7 cm high."""
    w, d = float(rng.uniform(0.18, 0.28)), float(rng.uniform(0.13, 0.2))
    h, t = float(rng.uniform(0.035, 0.07)), 0.006
    W, D = w + 2 * t, d + 2 * t
    mesh = G.create_box(W, D, t).translate((-W / 2, -D / 2, 0.0))
    for sx, sy, px, py in ((W, t, -W / 2, -D / 2), (W, t, -W / 2, D / 2 - t),
                           (t, D, -W / 2, -D / 2), (t, D, W / 2 - t, -D / 2)):
        mesh += G.create_box(sx, sy, h).translate((px, py, 0.0))
    return [(mesh, "body")]


def _standing(parts: list[Part], role_map: dict[str, str]) -> list[Part]:
    """A flat object (thin along z) stood on an edge: thin along x, its +x bottom edge at the origin."""
    up = _transformed(parts, _rot_y(np.pi / 2))
    v = _vertices(up)
    shift = np.array([-v[:, 0].max(), -(v[:, 1].min() + v[:, 1].max()) / 2, -v[:, 2].min()])
    return [(m.translate(shift), role_map.get(r, r)) for m, r in up]


def _grounded(parts: list[Part]) -> list[Part]:
    """Parts moved so that their lowest point is at z = 0."""
    z0 = _vertices(parts)[:, 2].min()
    return [(m.translate((0, 0, -z0)), r) for m, r in parts]


class _Layout:
    """Places objects one by one into a HeightField (see the module docstring)."""

    def __init__(self, config: SynthConfig, rng: np.random.Generator, lift: float):
        self.cfg, self.rng, self.lift = config, rng, lift
        self.hx, self.hy = config.clutter_half_extent_m
        self.field = HeightField((self.hx, self.hy))
        self.placed: list[Placed] = []
        self.radius: list[float] = []
        self._meshes: list[o3d.geometry.TriangleMesh] = []   # world triangles of each placed object
        self._lo: list[np.ndarray] = []                       # and the box around them
        self._hi: list[np.ndarray] = []
        self._samples: list[Optional[np.ndarray]] = []        # and its surface points (made when needed)
        self._scene: Optional[o3d.t.geometry.RaycastingScene] = None   # their triangles, rebuilt after a commit

    # ------------------------------------------------------------ helpers
    def _random_node(self, scale: float = 1.0) -> tuple[int, int]:
        xy = self.rng.uniform([-self.hx * scale, -self.hy * scale], [self.hx * scale, self.hy * scale])
        return self.field.node(xy)

    def _in_area(self, node: tuple[int, int]) -> bool:
        x, y = self.field.xy(node)
        return abs(x) <= self.hx + 0.08 and abs(y) <= self.hy + 0.08

    def _ray_start(self, other: int, maps: _Maps, d: np.ndarray) -> tuple[tuple[int, int], int]:
        """A node beyond earlier object `other` in direction d (row, col), and the steps back to its centre."""
        reach = int((self.radius[other] + maps.m * CELL_M) / CELL_M) + 4
        centre = self.field.node(self.placed[other].position[:2])
        return (int(round(centre[0] + reach * d[0])), int(round(centre[1] + reach * d[1]))), reach

    def _stable(self, maps: _Maps, node: tuple[int, int], z: float) -> Optional[tuple[int, ...]]:
        """Supporting objects of a drop that did not reach the table, or None when it would not stay."""
        share, centred, owners = self.field.support(maps, node, z)
        if share < SUPPORT_SHARE or not centred or not len(owners):
            return None
        if any(self.placed[o].mode == "lean" for o in owners):
            return None
        if 1 + max(self.placed[o].level for o in owners) > MAX_LEVEL:
            return None
        return tuple(int(o) for o in owners)

    def _commit(self, family: str, parts: list[Part], maps: _Maps, yaw: float, node: tuple[int, int], z: float,
                mode: str, support: tuple[int, ...] = (), xy: Optional[np.ndarray] = None) -> None:
        """Place the object at `node` (or at `xy` off the cell grid, entered into the field at its nearest
        node: within the maps' one-cell widening)."""
        index = len(self.placed)
        stacked = mode in ("stack", "packed")
        level = 1 + max(self.placed[o].level for o in support) if stacked else 1
        if xy is None:
            xy = self.field.xy(node)
        else:
            node = self.field.node(xy)
        self.field.add(maps, node, z, index)
        position = np.array([xy[0], xy[1], z])
        self.placed.append(Placed(family, parts, position, yaw, level, mode, support))
        v = _vertices(parts)
        self.radius.append(float(np.hypot(v[:, 0], v[:, 1]).max()))
        mesh = G()
        for m, _ in parts:
            mesh += m                                           # a new mesh: the parts stay as they are
        mesh.rotate(_rot_z(yaw), center=(0, 0, 0)).translate(position)
        self._samples.append(None)
        self._lo.append(mesh.get_min_bound())
        self._hi.append(mesh.get_max_bound())
        self._meshes.append(mesh)
        self._scene = None

    def _placed_samples(self, index: int) -> np.ndarray:
        """World surface points of placed object `index`, made when first needed."""
        if self._samples[index] is None:
            self._samples[index] = surface_samples(self._meshes[index], SNUG_SAMPLE_M).astype(np.float32)
        return self._samples[index]

    def _placed_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of world points to the triangles of everything placed."""
        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
            for mesh in self._meshes:
                self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        return self._scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()

    def _snug(self, shape: Shape, yaw: float, node: tuple[int, int], z: float,
              direction: np.ndarray) -> np.ndarray:
        """xy of the object moved on from `node` along `direction` (row, col) until its surface comes
        CONTACT_GAP_M from what is placed (both sides' samples against the other's triangles, bisection)."""
        R = _rot_z(yaw)
        xy0 = self.field.xy(node)
        d = np.array([direction[1], direction[0]], float)
        d /= np.linalg.norm(d)
        reach = SNUG_REACH_CELLS * CELL_M
        origin = np.array([xy0[0], xy0[1], z])
        own = shape.samples() @ R.T + origin
        margin = reach + 2 * SNUG_SAMPLE_M
        lo_box, hi_box = own.min(axis=0) - margin, own.max(axis=0) + margin
        # only points that can come within CONTACT_GAP_M over the reach can decide the gap
        nearby = [self._placed_samples(i) for i, (lo, hi) in enumerate(zip(self._lo, self._hi))
                  if (lo <= hi_box).all() and (hi >= lo_box).all()]
        theirs = np.concatenate(nearby) if nearby else np.zeros((0, 3), np.float32)
        theirs = theirs[((theirs >= lo_box) & (theirs <= hi_box)).all(axis=1)]
        if len(theirs):
            near = ((own >= theirs.min(axis=0) - margin) & (own <= theirs.max(axis=0) + margin)).all(axis=1)
            own = own[near]
            own = own[self._placed_distance(own) <= margin]
            theirs = theirs[shape.distance((theirs - origin) @ R) <= margin]
        else:
            own = own[:0]

        def gap(t: float) -> float:
            shift = np.array([t * d[0], t * d[1], 0.0])
            g = np.inf
            if len(own):
                g = min(g, float(self._placed_distance(own + shift).min()))
            if len(theirs):
                g = min(g, float(shape.distance((theirs - origin - shift) @ R).min()))
            return g

        if gap(0.0) < CONTACT_GAP_M:
            return xy0
        lo, hi = 0.0, reach
        if gap(hi) >= CONTACT_GAP_M:
            return xy0 + hi * d
        for _ in range(6):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if gap(mid) >= CONTACT_GAP_M else (lo, mid)
        return xy0 + lo * d

    def _slide(self, maps: _Maps, start: tuple[int, int], direction: np.ndarray, steps: int,
               floor: float) -> Optional[tuple[tuple[int, int], float]]:
        """Step from `start` along `direction` (unit, in cells) while the object stays at height `floor`;
        the last free node, or None when the start is not free there or nothing is met."""
        if not self.field.fits(maps, start) or abs(self.field.rest(maps, start, self.lift) - floor) > 1e-6:
            return None
        prev = start
        for k in range(1, steps + 1):
            node = (int(round(start[0] + k * direction[0])), int(round(start[1] + k * direction[1])))
            if node == prev:
                continue
            if not self.field.fits(maps, node):
                return None
            if self.field.rest(maps, node, self.lift) > floor + 1e-6:
                return prev, floor
            prev = node
        return None

    # ------------------------------------------------------------ placement modes
    def drop_free(self, family: str, shape: Shape, mode: str = "free", scale: float = 1.0,
                  table_only: bool = False, tries: int = 40) -> bool:
        """At random places in the area: on the table, or (unless table_only) stably on earlier objects."""
        for attempt in range(tries):
            if attempt % 10 == 0:
                yaw = float(self.rng.uniform(0, 2 * np.pi))
                maps = shape.maps(_rot_z(yaw))
            node = self._random_node(scale * (1 + 0.02 * attempt))
            if not self.field.fits(maps, node):
                continue
            z = self.field.rest(maps, node, self.lift)
            if z <= self.lift + 1e-6:
                self._commit(family, shape.parts, maps, yaw, node, z, mode)
                return True
            support = None if table_only else self._stable(maps, node, z)
            if support is not None:
                self._commit(family, shape.parts, maps, yaw, node, z, "stack", support)
                return True
        return False

    def touch(self, family: str, shape: Shape, tries: int = 8) -> bool:
        """On the table, slid against an earlier object (not a flat one, when there are others) from a random
        side; half the time turned like that object and slid along one of its axes (face to face for boxes)."""
        bases = [i for i, p in enumerate(self.placed) if p.mode != "flat"] or list(range(len(self.placed)))
        for attempt in range(tries):
            other = bases[int(self.rng.integers(len(bases)))]
            if self.rng.random() < 0.5:
                yaw = self.placed[other].yaw + np.pi / 2 * int(self.rng.integers(4))
                phi = self.placed[other].yaw + np.pi / 2 * int(self.rng.integers(4)) + self.rng.normal(0, 0.05)
            else:
                yaw, phi = (float(a) for a in self.rng.uniform(0, 2 * np.pi, 2))
            maps = shape.maps(_rot_z(yaw))
            d = np.array([np.sin(phi), np.cos(phi)])            # (row, col) = (y, x)
            start, reach = self._ray_start(other, maps, d)
            hit = self._slide(maps, start, -d, reach, self.lift)
            if hit is not None and self._in_area(hit[0]):
                xy = self._snug(shape, float(yaw), hit[0], hit[1], -d)
                self._commit(family, shape.parts, maps, float(yaw), hit[0], hit[1], "touch", (other,), xy)
                return True
        return False

    def stack(self, family: str, shape: Shape, tries: int = 8) -> bool:
        """Dropped onto the top face of an earlier object that stands on the table."""
        bases = [i for i, p in enumerate(self.placed) if p.level == 1 and p.mode not in ("lean", "tray")]
        if not bases:
            return False
        for attempt in range(tries):
            if attempt % 4 == 0:
                yaw = float(self.rng.uniform(0, 2 * np.pi))
                maps = shape.maps(_rot_z(yaw))
            base = bases[int(self.rng.integers(len(bases)))]
            xy = self.placed[base].position[:2] + self.rng.uniform(-0.3, 0.3, 2) * self.radius[base]
            node = self.field.node(xy)
            if not self.field.fits(maps, node):
                continue
            z = self.field.rest(maps, node, self.lift)
            support = self._stable(maps, node, z) if z > self.lift + 1e-6 else None
            if support is not None:
                self._commit(family, shape.parts, maps, yaw, node, z, "stack", support)
                return True
        return False

    def pack(self, family: str, shape: Shape, tray_index: int, inner: tuple[float, float],
             floor: float, tries: int = 10) -> bool:
        """Dropped into the tray and slid against a wall or an object already in it."""
        t = self.placed[tray_index]
        c, s = np.cos(t.yaw), np.sin(t.yaw)
        for attempt in range(tries):
            if attempt % 5 == 0:
                yaw = float(self.rng.uniform(0, 2 * np.pi))
                maps = shape.maps(_rot_z(yaw))
            u = self.rng.uniform(-0.25, 0.25, 2) * inner
            xy = t.position[:2] + np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
            phi = float(self.rng.uniform(0, 2 * np.pi))
            direction = np.array([np.sin(phi), np.cos(phi)])
            hit = self._slide(maps, self.field.node(xy), direction, int(max(inner) / CELL_M), floor)
            if hit is not None:
                xy = self._snug(shape, yaw, hit[0], hit[1], direction)
                self._commit(family, shape.parts, maps, yaw, hit[0], hit[1], "packed", (tray_index,), xy)
                return True
        return False

    def lean(self, family: str, flat_parts: list[Part], tries: int = 6) -> bool:
        """A book or plate stood on its edge near an earlier object and tilted onto it."""
        shape = Shape(_standing(flat_parts, {"label_x": "label"}))
        height = float(shape.vertices[:, 2].max())
        bases = [i for i, p in enumerate(self.placed) if p.mode not in ("lean", "flat")]
        if not bases:
            return False
        for _ in range(tries):
            other = bases[int(self.rng.integers(len(bases)))]
            phi = float(self.rng.uniform(0, 2 * np.pi))
            yaw = phi + np.pi                                   # local +x (the tilt) points at the neighbour
            maps = shape.maps(_rot_z(yaw))
            d = np.array([np.sin(phi), np.cos(phi)])
            start, reach = self._ray_start(other, maps, d)
            hit = self._slide(maps, start, -d, reach, self.lift)
            if hit is None:
                continue
            back = self.rng.uniform(0.15, 0.5) * height / CELL_M
            node = (int(round(hit[0][0] + back * d[0])), int(round(hit[0][1] + back * d[1])))
            angle = self._lean_angle(shape, yaw, node)
            if angle is None or not self._in_area(node):
                continue
            maps = shape.maps(_rot_z(yaw) @ _rot_y(angle))
            _, _, owners = self.field.support(maps, node, self.lift)
            if not len(owners):
                continue
            parts = _transformed(shape.parts, _rot_y(angle))
            self._commit(family, parts, maps, yaw, node, self.lift, "lean", tuple(int(o) for o in owners))
            return True
        return False

    def _lean_angle(self, shape: Shape, yaw: float, node: tuple[int, int]) -> Optional[float]:
        """Largest tilt (radians) free of the placed objects, refined to 0.5 degrees; None if nothing is met."""
        def free(deg: float) -> bool:
            maps = shape.maps(_rot_z(yaw) @ _rot_y(np.radians(deg)))
            return self.field.fits(maps, node) and self.field.clearance(maps, node) <= self.lift + 1e-6

        if not free(0.0):
            return None
        lo = 0.0
        for deg in LEAN_DEG:
            if not free(float(deg)):
                hi = float(deg)
                for _ in range(3):
                    mid = (lo + hi) / 2
                    lo, hi = (mid, hi) if free(mid) else (lo, mid)
                return np.radians(lo) if lo >= LEAN_DEG[0] else None
            lo = float(deg)
        return None


def place_clutter(config: SynthConfig, rng: np.random.Generator, lift: float) -> list[Placed]:
    """Draw and place the objects of a clutter scene: a tray with objects packed in it (tray_prob), books and
    plates lying on the table (flat_objects), then objects that lean (lean_prob), stack (stack_prob), touch
    (touch_prob) or stand free; min_objects..max_objects in all (fewer when no place is found)."""
    lay = _Layout(config, rng, lift)
    n = int(rng.integers(config.min_objects, config.max_objects + 1))
    flats = [f for f in FLAT_FAMILIES if f in config.families]
    others = [f for f in config.families if f not in FLAT_FAMILIES] or list(config.families)

    def draw(pool: list[str]) -> tuple[str, list[Part]]:
        fam = str(pool[int(rng.integers(len(pool)))])
        return fam, _grounded(BUILDERS[fam](rng))

    if rng.random() < config.tray_prob:
        shape = Shape(tray(rng))
        if lay.drop_free("tray", shape, mode="tray", scale=0.4, table_only=True):
            v = shape.vertices
            inner = (float(np.ptp(v[:, 0])) - 0.012, float(np.ptp(v[:, 1])) - 0.012)
            floor = lift + 0.006 + GAP_M                        # on the tray's floor (6 mm thick)
            for _ in range(min(int(round(rng.uniform(*config.tray_objects))), n - 1)):
                fam, parts = draw(others)
                lay.pack(fam, Shape(parts), 0, inner, floor)    # the tray is object 0
    if flats:
        for _ in range(min(int(round(rng.uniform(*config.flat_objects))), n - len(lay.placed))):
            fam, parts = draw(flats)
            shape = Shape(parts)
            if not (lay.placed and rng.random() < config.touch_prob and lay.touch(fam, shape, tries=4)):
                lay.drop_free(fam, shape, mode="flat", table_only=True)
    failures = 0
    while len(lay.placed) < n and failures < 3:
        u = rng.random()
        done = False
        if u < config.lean_prob and flats and lay.placed:
            fam, parts = draw(flats)
            done = lay.lean(fam, parts)
            shape = None if done else Shape(parts)
        else:
            fam, parts = draw(others)
            shape = Shape(parts)
            if u < config.lean_prob + config.stack_prob and lay.placed:
                done = lay.stack(fam, shape)
        if not done and lay.placed and rng.random() < config.touch_prob:
            done = lay.touch(fam, shape)
        if not done:
            done = lay.drop_free(fam, shape)
        if not done:
            failures += 1
            log.debug("clutter: no place for a %s after %d objects", fam, len(lay.placed))
    return lay.placed
