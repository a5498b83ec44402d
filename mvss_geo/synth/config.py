"""Generator configuration: one frozen dataclass whose fields are the knobs of the domain gap.

`SynthConfig.for_domain("pretrain" | "target" | "clutter", **overrides)` gives the defaults of a domain;
`cfg.replace(...)` changes knobs; `SynthConfig.from_dict` rejects unknown keys.
Ranges are (low, high) tuples sampled uniformly per scene (lighting, layout) or per frame (sensor).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

from mvss_geo.errors import ConfigError

#: every object family the generator can build (see mvss_geo/synth/shapes.py)
ALL_FAMILIES = ("box", "cylinder", "can", "bottle", "mug", "sphere", "cone", "bowl", "torus", "capsule", "book",
                "plate")
#: TOD-like: simple primitives
PRETRAIN_FAMILIES = ("box", "cylinder", "sphere", "cone")
#: GraspNet-like: household compositions (plus boxes, which GraspNet has plenty of)
TARGET_FAMILIES = ("box", "can", "bottle", "mug", "bowl", "torus", "capsule", "book")
#: GraspNet-like objects in contact: the target families plus plates (flat objects lie and lean)
CLUTTER_FAMILIES = TARGET_FAMILIES + ("plate",)
DOMAINS = ("pretrain", "target", "clutter")
#: object placement: apart on the table with some tangent footprints ("scatter"), or in contact ("clutter",
#: mvss_geo/synth/clutter.py: touching, stacked, leaning, packed in a tray)
LAYOUTS = ("scatter", "clutter")
#: knobs of the contact layout; left out of the digest at their defaults, so the digests of configurations
#: that do not use them do not depend on them
CLUTTER_KNOBS = ("layout", "tray_prob", "tray_objects", "flat_objects", "stack_prob", "lean_prob")
#: kinds of camera path: a smooth orbit arc (GraspNet-like) or independent random views (TOD-like)
TRAJECTORIES = ("arc", "random")

Range = tuple[float, float]


@dataclass(frozen=True)
class SynthConfig:
    """All knobs of the tabletop generator. Lengths in metres, angles in degrees.

    Intrinsics fx, fy, cx, cy are given for 640x480 and scaled to the render size.
    """

    domain: str = "target"
    # --- scene content
    families: tuple[str, ...] = TARGET_FAMILIES
    min_objects: int = 4
    max_objects: int = 12
    touch_prob: float = 0.35          # chance an object is placed tangent to an earlier one
    clutter_half_extent_m: tuple[float, float] = (0.22, 0.17)  # half size (x, y) of the area objects stand in
    layout: str = "scatter"           # "scatter" or "clutter" (objects in contact; the knobs below)
    tray_prob: float = 0.0            # clutter: chance of an open tray (an object) with objects packed into it
    tray_objects: Range = (2.0, 4.0)  # clutter: objects packed into the tray
    flat_objects: Range = (1.0, 3.0)  # clutter: books and plates lying flat on the table (placed first)
    stack_prob: float = 0.0           # clutter: chance an object is dropped onto an earlier object's top face
    lean_prob: float = 0.0            # clutter: chance an object is a book or plate leaning on an earlier object
    # --- appearance
    textures: bool = True             # procedural textures on objects
    texture_prob: float = 0.85        # share of object parts that get a texture (when textures)
    table_texture: bool = True        # procedural texture on table and floor
    saturation: Range = (0.2, 0.9)
    value: Range = (0.25, 0.95)
    # --- lighting (per scene)
    light_elevation_deg: Range = (20.0, 65.0)
    ambient: Range = (0.2, 0.4)
    exposure: Range = (0.8, 1.35)
    light_tint: float = 0.15          # max per-channel deviation of the light colour from white
    # --- camera
    trajectory: str = "arc"
    radius_m: Range = (0.4, 1.0)
    elevation_deg: Range = (30.0, 70.0)
    arc_deg: Range = (60.0, 180.0)    # azimuth span of one sequence
    jitter_m: float = 0.003           # smooth positional jitter amplitude
    jitter_deg: float = 0.4           # smooth look-at jitter amplitude
    fx: float = 580.0
    fy: float = 580.0
    cx: float = 319.5
    cy: float = 239.5
    # --- sensor model (Kinect-like); sensor=False gives clean depth and colour
    sensor: bool = True
    depth_noise_base_m: float = 0.0008   # sigma_z = base + z2 * z^2
    depth_noise_z2: float = 0.0025       # per m^2
    disparity_step_px: float = 0.125     # disparity quantisation (Kinect: 1/8 px); 0 = off
    baseline_m: float = 0.075
    edge_dropout: float = 0.6            # drop probability on depth discontinuities (dilated 1 px)
    edge_threshold_m: float = 0.02
    holes: Range = (0.0, 4.0)            # number of random missing-depth ellipses per frame
    hole_size_px: Range = (8.0, 45.0)    # ellipse semi-axis at 640x480
    dark_dropout: float = 0.5            # drop probability on very dark surfaces
    dark_threshold: float = 0.08         # albedo luminance (0..1) below which a material is "dark"
    grazing_deg: float = 80.0            # no depth beyond this incidence angle
    range_m: Range = (0.2, 4.0)          # no depth outside this working range (clean depth has none)
    color_noise: float = 4.0             # sigma on 0..255
    blur_sigma: float = 0.7              # Gaussian blur of the colour image (px at 640x480); 0 = off

    def __post_init__(self) -> None:
        if self.domain not in DOMAINS:
            raise ConfigError(f"synth config: domain must be one of {DOMAINS}, got {self.domain!r}")
        unknown = [f for f in self.families if f not in ALL_FAMILIES]
        if unknown or not self.families:
            raise ConfigError(f"synth config: unknown or empty families {unknown or self.families}; known: {ALL_FAMILIES}")
        if self.layout not in LAYOUTS:
            raise ConfigError(f"synth config: layout must be one of {LAYOUTS}, got {self.layout!r}")
        for name in ("touch_prob", "tray_prob", "stack_prob", "lean_prob", "texture_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"synth config: {name} must be in [0, 1], got {getattr(self, name)}")
        if self.trajectory not in TRAJECTORIES:
            raise ConfigError(f"synth config: trajectory must be one of {TRAJECTORIES}, got {self.trajectory!r}")
        if not 1 <= self.min_objects <= self.max_objects <= 30:
            raise ConfigError(f"synth config: need 1 <= min_objects <= max_objects <= 30, got "
                              f"{self.min_objects}, {self.max_objects}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "Range" and (len(v) != 2 or v[0] > v[1]):
                raise ConfigError(f"synth config: {f.name} must be (low, high) with low <= high, got {v}")
        if self.radius_m[0] <= 0.05:
            raise ConfigError(f"synth config: radius_m {self.radius_m} puts the camera inside the objects")

    # ------------------------------------------------------------ builders
    @classmethod
    def for_domain(cls, domain: str, **overrides: Any) -> "SynthConfig":
        """Defaults of `domain` ("pretrain": TOD-like, "target": GraspNet-like, "clutter": the target's
        appearance, sensor and camera with the objects in contact), then `overrides`."""
        if domain == "target":
            base: dict[str, Any] = {}
        elif domain == "clutter":
            base = dict(families=CLUTTER_FAMILIES, layout="clutter", min_objects=9, max_objects=14, touch_prob=1.0,
                        clutter_half_extent_m=(0.13, 0.1), tray_prob=0.6, tray_objects=(3.0, 5.0), stack_prob=0.45,
                        lean_prob=0.15, flat_objects=(1.0, 3.0))
        elif domain == "pretrain":
            base = dict(
                families=PRETRAIN_FAMILIES, textures=False, table_texture=False,
                saturation=(0.5, 1.0), value=(0.5, 1.0),
                light_elevation_deg=(60.0, 90.0), ambient=(0.35, 0.5), exposure=(1.0, 1.0), light_tint=0.0,
                trajectory="random", elevation_deg=(25.0, 85.0), jitter_m=0.0, jitter_deg=0.0,
                sensor=False,
            )
        else:
            raise ConfigError(f"synth config: domain must be one of {DOMAINS}, got {domain!r}")
        base.update(overrides)
        return cls.from_dict({"domain": domain, **base})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SynthConfig":
        """Build from a (JSON) dict; unknown keys raise ConfigError."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ConfigError(f"synth config: unknown option(s) {unknown}; known: {sorted(names)}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        return cls(**kw)

    def replace(self, **changes: Any) -> "SynthConfig":
        return self.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    def digest(self) -> str:
        """Short stable hash of the configuration (recorded next to written data)."""
        d = self.to_dict()
        defaults = SynthConfig().to_dict()
        for k in CLUTTER_KNOBS:
            if d[k] == defaults[k]:
                del d[k]
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]
