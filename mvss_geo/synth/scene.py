"""Scene sampling: a table, a floor, 4-12 objects resting on the table with random yaw, materials, light.

With `layout="clutter"` the objects are placed in contact instead (mvss_geo/synth/clutter.py).

World frame = table frame: the table top is the plane z = 0, z up, the clutter is
centred on the origin. Everything is drawn from one numpy Generator seeded with the scene
seed, so a seed gives the same scene every time.
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from mvss_geo.synth.clutter import place_clutter
from mvss_geo.synth.config import SynthConfig
from mvss_geo.synth.shapes import BUILDERS, footprint_radius
from mvss_geo.synth.textures import CHECKER, FLAT, LABEL, NOISE, STRIPES, Material

TABLE_THICKNESS_M = 0.03
#: objects float this far above the table so that their bottoms do not z-fight with the table top
LIFT_M = 0.001
FLOOR_DEPTH_M = 0.72


@dataclass
class ScenePart:
    """One mesh (in its object's local frame) with its material."""

    mesh: o3d.geometry.TriangleMesh
    material: Material


@dataclass
class SceneObject:
    """An object standing on the table: local parts placed by a yaw about z and a position."""

    instance: int            # label value, 1..N
    family: str
    parts: list[ScenePart]
    position: np.ndarray     # (3,) world position of the local origin (z = LIFT_M on the table, higher stacked)
    yaw: float               # radians
    radius: float            # footprint radius (m)
    placement: str = "scatter"  # clutter layout: how it was placed (clutter.Placed.mode: tray, packed, stack, ...)

    @property
    def T_world_obj(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = self.position
        return T


@dataclass
class Lighting:
    direction: np.ndarray    # unit vector towards the light (world)
    ambient: float
    rgb: np.ndarray          # light colour times exposure


@dataclass
class Scene:
    seed: int
    objects: list[SceneObject]
    table_size: tuple[float, float]   # (x, y) metres, centred on the origin
    table: ScenePart         # a thin box, top face at z = 0 (world frame)
    floor: ScenePart
    lighting: Lighting
    background_rgb: np.ndarray


def _colour(rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(*cfg.saturation), rng.uniform(*cfg.value)))


def _extent(mesh: o3d.geometry.TriangleMesh, axis: np.ndarray) -> tuple[float, float]:
    a = np.asarray(mesh.vertices) @ axis
    return float(a.min()), float(a.max())


def _object_material(role: str, mesh: o3d.geometry.TriangleMesh, body: np.ndarray,
                     rng: np.random.Generator, cfg: SynthConfig) -> Material:
    """Material of one part. Without textures every part of an object has the body colour."""
    if not cfg.textures:
        return Material(FLAT, body)
    if role == "cap":
        return Material(FLAT, _colour(rng, cfg))
    if role == "handle" or rng.random() >= cfg.texture_prob:
        return Material(FLAT, body)
    c2, c3 = _colour(rng, cfg), np.full(3, rng.choice([0.05, 0.95]))
    if role.startswith("label"):
        axis = {"label": [0, 0, 1.0], "label_x": [1.0, 0, 0], "label_y": [0, 1.0, 0]}[role]
        axis = np.array(axis)
        lo, hi = _extent(mesh, axis)
        f0, f1 = sorted(rng.uniform(0.1, 0.9, size=2))
        f1 = max(f1, f0 + 0.25)
        return Material(LABEL, body, c2, c3, scale=rng.uniform(0.01, 0.025), axis=axis,
                        band=(lo + f0 * (hi - lo), lo + min(f1, 0.95) * (hi - lo)))
    kind = int(rng.choice([STRIPES, CHECKER, NOISE]))
    axis = rng.normal(size=3)
    return Material(kind, body, c2, scale=rng.uniform(0.008, 0.03), axis=axis / np.linalg.norm(axis))


def _surface_material(rng: np.random.Generator, cfg: SynthConfig, floor: bool) -> Material:
    base = _colour(rng, cfg) * (0.5 if floor else 1.0)
    if not cfg.table_texture:
        return Material(FLAT, base)
    kind = int(rng.choice([NOISE, STRIPES, CHECKER, FLAT], p=[0.4, 0.25, 0.25, 0.1]))
    c2 = np.clip(base * rng.uniform(0.4, 0.8) + rng.uniform(0, 0.2, 3), 0, 1)
    scale = rng.uniform(0.03, 0.12) if kind != NOISE else rng.uniform(0.02, 0.08)
    ang = rng.uniform(0, np.pi)
    return Material(kind, base, c2, scale=scale, axis=np.array([np.cos(ang), np.sin(ang), 0.0]))


def _place(radius: float, placed: list[SceneObject], rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """A free (x, y) for a footprint of `radius`: tangent to an earlier object with touch_prob, else uniform."""
    hx, hy = cfg.clutter_half_extent_m
    for attempt in range(300):
        grow = 1.0 + 0.01 * attempt  # the area widens when it is crowded
        if placed and rng.random() < cfg.touch_prob:
            other = placed[int(rng.integers(len(placed)))]
            ang = rng.uniform(0, 2 * np.pi)
            xy = other.position[:2] + (other.radius + radius) * np.array([np.cos(ang), np.sin(ang)])
            if abs(xy[0]) > hx * grow + 0.05 or abs(xy[1]) > hy * grow + 0.05:
                continue
        else:
            xy = rng.uniform([-hx * grow, -hy * grow], [hx * grow, hy * grow])
        if all(np.linalg.norm(xy - o.position[:2]) >= 0.98 * (o.radius + radius) for o in placed):
            return xy
    return xy  # crowded: accept an overlap rather than lose the object


def _clutter_objects(config: SynthConfig, rng: np.random.Generator) -> list[SceneObject]:
    """Objects in contact (mvss_geo/synth/clutter.py), then their materials."""
    objects = []
    for i, p in enumerate(place_clutter(config, rng, LIFT_M)):
        body = _colour(rng, config)
        parts = [ScenePart(m, _object_material(role, m, body, rng, config)) for m, role in p.parts]
        objects.append(SceneObject(i + 1, p.family, parts, p.position, p.yaw, footprint_radius(p.parts), p.mode))
    return objects


def sample_scene(config: SynthConfig, seed: int) -> Scene:
    """Draw a complete scene (objects, materials, lighting) from `seed`."""
    rng = np.random.default_rng([int(seed), 0])
    objects: list[SceneObject] = _clutter_objects(config, rng) if config.layout == "clutter" else []
    n = int(rng.integers(config.min_objects, config.max_objects + 1)) if config.layout == "scatter" else 0
    for i in range(n):
        family = str(config.families[int(rng.integers(len(config.families)))])
        raw = BUILDERS[family](rng)
        radius = footprint_radius(raw)
        body = _colour(rng, config)
        parts = [ScenePart(m, _object_material(role, m, body, rng, config)) for m, role in raw]
        xy = _place(radius, objects, rng, config)
        objects.append(SceneObject(i + 1, family, parts, np.array([xy[0], xy[1], LIFT_M]),
                                   float(rng.uniform(0, 2 * np.pi)), radius))
    sx, sy = rng.uniform(1.0, 1.6), rng.uniform(0.7, 1.0)
    table = o3d.geometry.TriangleMesh.create_box(sx, sy, TABLE_THICKNESS_M).translate(
        (-sx / 2, -sy / 2, -TABLE_THICKNESS_M))
    floor = o3d.geometry.TriangleMesh.create_box(8.0, 8.0, 0.01).translate((-4.0, -4.0, -FLOOR_DEPTH_M - 0.01))
    el = np.radians(rng.uniform(*config.light_elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    tint = 1.0 + rng.uniform(-config.light_tint, config.light_tint, 3)
    lighting = Lighting(direction, float(rng.uniform(*config.ambient)), rng.uniform(*config.exposure) * tint)
    return Scene(int(seed), objects, (sx, sy), ScenePart(table, _surface_material(rng, config, floor=False)),
                 ScenePart(floor, _surface_material(rng, config, floor=True)), lighting,
                 background_rgb=np.full(3, 0.1))
