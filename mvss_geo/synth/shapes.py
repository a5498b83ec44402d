"""Object families as Open3D triangle-mesh compositions, in the object's local frame.

Local frame: z up, the object rests on z = 0 and is centred on the z axis. Each builder
returns parts `(mesh, role)`; all parts of one object share one instance label, the role
("body", "cap", "handle", "label" / "label_x" / "label_y": a printed band along local z / x / y)
picks the material. Sizes are in metres (3-25 cm).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import open3d as o3d

G = o3d.geometry.TriangleMesh
Part = tuple[o3d.geometry.TriangleMesh, str]


def _cylinder(r: float, h: float, res: int = 24, z0: float = 0.0, open_top: bool = False) -> G:
    m = G.create_cylinder(radius=r, height=h, resolution=res, split=1)
    if open_top:  # vertex 0 is the centre of the top cap: removing it opens the tube
        mask = np.zeros(len(m.vertices), dtype=bool)
        mask[0] = True
        m.remove_vertices_by_mask(mask)
    return m.translate((0.0, 0.0, z0 + h / 2))


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def box(rng: np.random.Generator) -> list[Part]:
    w, d, h = _u(rng, 0.04, 0.2), _u(rng, 0.04, 0.16), _u(rng, 0.03, 0.2)
    return [(G.create_box(w, d, h).translate((-w / 2, -d / 2, 0.0)), "body")]


def cylinder(rng: np.random.Generator) -> list[Part]:
    return [(_cylinder(_u(rng, 0.02, 0.06), _u(rng, 0.04, 0.2)), "body")]


def can(rng: np.random.Generator) -> list[Part]:
    """A can with a label band; one in four lies on its side."""
    r, h = _u(rng, 0.025, 0.05), _u(rng, 0.06, 0.16)
    m = _cylinder(r, h, res=28)
    if rng.random() < 0.25:  # lying: the axis (and the label band) along local y
        m.rotate(_rot_x(np.pi / 2), center=(0, 0, 0)).translate((0.0, h / 2, r))
        return [(m, "label_y")]
    return [(m, "label")]


def bottle(rng: np.random.Generator) -> list[Part]:
    r, h = _u(rng, 0.025, 0.045), _u(rng, 0.09, 0.16)
    rn, hs, hn = min(_u(rng, 0.009, 0.015), 0.4 * r), _u(rng, 0.02, 0.04), _u(rng, 0.02, 0.035)
    body = _cylinder(r, h, res=24)
    shoulder = G.create_cone(radius=r, height=hs * r / max(r - rn, 1e-3), resolution=24).translate((0, 0, h))
    neck = _cylinder(rn, hn + hs, res=16, z0=h)
    cap = _cylinder(rn * 1.15, 0.015, res=16, z0=h + hs + hn)
    return [(body, "label"), (shoulder, "body"), (neck, "body"), (cap, "cap")]


def mug(rng: np.random.Generator) -> list[Part]:
    r, h = _u(rng, 0.035, 0.05), _u(rng, 0.07, 0.11)
    tube = 0.007
    handle = G.create_torus(torus_radius=h * 0.28, tube_radius=tube, radial_resolution=20, tubular_resolution=8)
    handle.rotate(_rot_x(np.pi / 2), center=(0, 0, 0)).translate((r + h * 0.08, 0.0, h / 2))
    return [(_cylinder(r, h, res=28, open_top=True), "body"), (handle, "handle")]


def sphere(rng: np.random.Generator) -> list[Part]:
    r = _u(rng, 0.025, 0.07)
    return [(G.create_sphere(radius=r, resolution=16).translate((0, 0, r)), "body")]


def cone(rng: np.random.Generator) -> list[Part]:
    return [(G.create_cone(radius=_u(rng, 0.03, 0.07), height=_u(rng, 0.05, 0.15), resolution=24), "body")]


def bowl(rng: np.random.Generator) -> list[Part]:
    """An open spherical cap (thin shell, seen from inside and outside)."""
    r = _u(rng, 0.05, 0.09)
    m = G.create_sphere(radius=r, resolution=20)
    cut = r * _u(rng, -0.1, 0.25)
    m.remove_vertices_by_mask(np.asarray(m.vertices)[:, 2] > cut)
    return [(m.translate((0, 0, r)), "body")]


def torus(rng: np.random.Generator) -> list[Part]:
    tube = _u(rng, 0.01, 0.025)
    m = G.create_torus(torus_radius=_u(rng, 0.03, 0.07) + tube, tube_radius=tube,
                       radial_resolution=28, tubular_resolution=12)
    return [(m.translate((0, 0, tube)), "body")]


def capsule(rng: np.random.Generator) -> list[Part]:
    """A cylinder with hemispherical ends, lying on its side along local x."""
    r, length = _u(rng, 0.015, 0.04), _u(rng, 0.04, 0.15)
    body = _cylinder(r, length, res=20, z0=-length / 2)
    ends = [G.create_sphere(radius=r, resolution=12).translate((0, 0, s * length / 2)) for s in (-1, 1)]
    parts = [(body, "body")] + [(e, "cap") for e in ends]
    for m, _ in parts:
        m.rotate(_rot_y(np.pi / 2), center=(0, 0, 0)).translate((0, 0, r))
    return parts


def book(rng: np.random.Generator) -> list[Part]:
    """A book or magazine lying flat (cover + page block)."""
    w, d = _u(rng, 0.1, 0.24), _u(rng, 0.08, 0.18)
    h = _u(rng, 0.005, 0.04)
    cover = G.create_box(w, d, h).translate((-w / 2, -d / 2, 0.0))
    return [(cover, "label_x")]  # a printed band across the cover


def plate(rng: np.random.Generator) -> list[Part]:
    """A plate or saucer lying flat: a shallow disc with a printed rim band."""
    r, h = _u(rng, 0.07, 0.125), _u(rng, 0.01, 0.02)
    return [(_cylinder(r, h, res=32), "label_x")]


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


#: family name -> builder(rng) -> parts in the local frame
BUILDERS: dict[str, Callable[[np.random.Generator], list[Part]]] = {
    "box": box, "cylinder": cylinder, "can": can, "bottle": bottle, "mug": mug, "sphere": sphere,
    "cone": cone, "bowl": bowl, "torus": torus, "capsule": capsule, "book": book, "plate": plate,
}


def footprint_radius(parts: list[Part]) -> float:
    """Radius of the smallest z-axis-centred circle around the parts' xy extent."""
    v = np.concatenate([np.asarray(m.vertices)[:, :2] for m, _ in parts])
    return float(np.sqrt((v ** 2).sum(axis=1)).max())
