"""CPU ray-cast renderer (Open3D RaycastingScene) and the in-memory API for trainers.

One SceneRenderer per scene: the ray-casting scene, the per-geometry lookup tables and
the camera ray grid are built once and reused for every frame. Per frame, one
`cast_rays` gives t_hit (= depth, since the ray directions have unit z in the camera
frame), geometry ids (-> instance labels and materials) and triangle normals (-> shading).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import open3d as o3d

from mvss_geo.errors import ConfigError
from mvss_geo.frame import InMemorySequence, RGBDFrame
from mvss_geo.synth.camera import camera_path, intrinsics, random_views
from mvss_geo.synth.config import SynthConfig
from mvss_geo.synth.raycast import INVALID_ID, cast_adaptive
from mvss_geo.synth.scene import FLOOR_DEPTH_M, Scene, sample_scene
from mvss_geo.synth.sensor import noise_bank, sensor_colour, sensor_depth
from mvss_geo.synth.textures import FLAT, Material, MaterialTable, lambert

log = logging.getLogger(__name__)


@dataclass
class Render:
    """One rendered view. depth_m is the sensor depth (= depth_clean_m when the sensor is off)."""

    rgb: np.ndarray            # H x W x 3 uint8
    depth_m: np.ndarray        # H x W float32, 0 = missing
    depth_clean_m: np.ndarray  # H x W float32, 0 = no surface
    labels: np.ndarray         # H x W int32, 0 background (table, floor), 1..N objects
    T_world_cam: np.ndarray    # 4 x 4
    K: np.ndarray              # 3 x 3

    def to_frame(self, index: int = 0, clean_depth: bool = False) -> RGBDFrame:
        return RGBDFrame(rgb=self.rgb, depth_m=self.depth_clean_m if clean_depth else self.depth_m, K=self.K,
                         timestamp=float(index), T_world_cam=self.T_world_cam, labels=self.labels,
                         name=f"{index:04d}")


class SceneRenderer:
    """Renders one Scene from any camera pose at width x height.

    Args:
        threads: ray-casting threads (1 by default: the generator is meant to run one per core).
        ray_levels: adaptive ray casting (mvss_geo/synth/raycast.py): 0 traces every pixel, k >= 1
            starts from every 2**k-th pixel (identical but for surfaces under ~2**k px).
            None: 2 from 640 pixels wide, 1 from 320, else 0.
    """

    def __init__(self, scene: Scene, config: SynthConfig, width: int = 640, height: int = 480, threads: int = 1,
                 ray_levels: Optional[int] = None):
        self.scene, self.config, self.width, self.height, self.threads = scene, config, width, height, threads
        self.ray_levels = (2 if width >= 640 else 1 if width >= 320 else 0) if ray_levels is None else ray_levels
        self.K = intrinsics(config, width, height)
        self._rc = o3d.t.geometry.RaycastingScene(nthreads=threads)
        materials: list[Material] = []
        frames: list[tuple[np.ndarray, float]] = []
        instances: list[int] = []

        def add(mesh: o3d.geometry.TriangleMesh, material: Material, origin: np.ndarray, yaw: float, inst: int):
            gid = self._rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            if gid != len(materials):
                raise RuntimeError(f"RaycastingScene returned geometry id {gid}, expected {len(materials)}")
            materials.append(material)
            frames.append((origin, yaw))
            instances.append(inst)

        zero = np.zeros(3)
        add(scene.table.mesh, scene.table.material, zero, 0.0, 0)
        add(scene.floor.mesh, scene.floor.material, zero, 0.0, 0)
        for obj in scene.objects:
            T = obj.T_world_obj
            for part in obj.parts:
                add(o3d.geometry.TriangleMesh(part.mesh).transform(T), part.material, obj.position, obj.yaw,
                    obj.instance)
        materials.append(Material(c1=scene.background_rgb))  # last row: the ray hit nothing
        frames.append((zero, 0.0))
        instances.append(0)
        #: geometry id -> instance label (last entry: no hit)
        self.instance_of_geometry = np.array(instances, dtype=np.int32)
        self.materials = MaterialTable(materials, frames)
        # table and floor textures become images; a texel is about one pixel seen from 0.4 m
        sx, sy = scene.table_size
        texel = max(0.0015, 0.4 / self.K[0, 0])
        if scene.table.material.kind != FLAT:
            self.materials.bake(0, (-sx / 2, sx / 2), (-sy / 2, sy / 2), 0.0, texel)
        if scene.floor.material.kind != FLAT:
            self.materials.bake(1, (-2.5, 2.5), (-2.5, 2.5), -FLOOR_DEPTH_M, 4 * texel)
        log.debug("scene %d: %d objects, %d meshes, %dx%d, ray levels %d", scene.seed, len(scene.objects),
                  len(instances) - 1, width, height, self.ray_levels)
        # colours are stored premultiplied by the light colour x 255 (linear in them: shading then only
        # multiplies by the Lambert intensity); rays that hit nothing keep the unlit background
        n_rows = len(materials)
        self._tint = np.asarray(scene.lighting.rgb, dtype=np.float32) * np.float32(255.0)
        self.materials.scale_colours(self._tint, np.arange(n_rows - 1))
        self.materials.scale_colours(np.full(3, 255.0, np.float32), [n_rows - 1])
        #: luminance weights on the premultiplied colours (the IR return depends on the material only)
        self._lum = (np.array([0.299, 0.587, 0.114], dtype=np.float32) / self._tint).astype(np.float32)
        # camera ray directions (unit z): x and y per column and row
        self._x_cam = ((np.arange(width, dtype=np.float32) - self.K[0, 2]) / self.K[0, 0]).astype(np.float32)
        self._y_cam = ((np.arange(height, dtype=np.float32) - self.K[1, 2]) / self.K[1, 1]).astype(np.float32)
        self._K_inv = np.linalg.inv(np.asarray(self.K, dtype=np.float64))
        u, v = np.meshgrid(self._x_cam, self._y_cam)
        self._dirs_cam = np.stack([u, v, np.ones_like(u)], axis=-1).reshape(-1, 3).astype(np.float32)
        self._dir_norm = np.linalg.norm(self._dirs_cam, axis=1).reshape(height, width)  # the same after any rotation
        # sensor noise images of the scene; each frame takes random windows of them (see sensor.py)
        self._colour_bank = self._depth_bank = None
        if config.sensor:
            bank_rng = np.random.default_rng([scene.seed, 4])
            self._colour_bank = np.rint(noise_bank(bank_rng, width, height, 3) * config.color_noise).astype(np.int16)
            self._depth_bank = noise_bank(bank_rng, width, height)

    def render(self, T_world_cam: np.ndarray, rng: Optional[np.random.Generator] = None,
               sensor: Optional[bool] = None) -> Render:
        """Render the view from camera-to-world pose T_world_cam (4x4).

        rng draws the sensor noise (required when the sensor model is on); sensor=None follows the config.
        """
        h, w = self.height, self.width
        R = np.asarray(T_world_cam[:3, :3], dtype=np.float32)
        origin = np.asarray(T_world_cam[:3, 3], dtype=np.float32)
        dirs = self._world_dirs(R)
        light = self.scene.lighting
        hits = cast_adaptive(self._rc, origin, dirs, self.threads, self.ray_levels, light=light.direction,
                             normals=False, planar=True)
        gid = hits.gid.reshape(-1)
        missed = np.flatnonzero(gid == INVALID_ID)
        g = gid.astype(np.intp)  # row ids for gathers; the last row: no hit
        g[missed] = len(self.instance_of_geometry) - 1
        depth = hits.t
        depth.reshape(-1)[missed] = 0.0
        labels = self.instance_of_geometry.take(g).reshape(h, w)
        colour = self.materials.albedo(g, origin, dirs.reshape(3, -1), depth.reshape(-1), planar=True,
                                       camera=(R.astype(np.float64) @ self._K_inv, w, h))  # x light x 255
        use_sensor = self.config.sensor if sensor is None else sensor
        if use_sensor:  # the IR return depends on the material, not on the visible light
            reflectance = cv2.transform(colour.reshape(h, w, 3), self._lum[None, :])
        intensity = lambert(hits.n_dot_l, hits.n_dot_d, light.ambient)
        intensity.reshape(-1)[missed] = 1.0  # background: unlit
        # colour x intensity, rounded and saturated to uint8
        rgb = cv2.multiply(colour.reshape(h, w, 3), cv2.merge((intensity, intensity, intensity)), dtype=cv2.CV_8U)
        if use_sensor:
            if rng is None:
                raise ConfigError("SceneRenderer.render: the sensor model needs an rng (e.g. frame_rng(seed, i))")
            cos_inc = np.abs(hits.n_dot_d)
            cos_inc /= self._dir_norm
            depth_s = sensor_depth(depth, cos_inc, reflectance, self.config, rng, self._depth_bank)
            rgb = sensor_colour(rgb, self.config, rng, self._colour_bank)
        else:
            depth_s = depth
        return Render(rgb, depth_s, depth, labels, np.array(T_world_cam, dtype=np.float64), self.K)

    def _world_dirs(self, R: np.ndarray) -> np.ndarray:
        """3 x H x W float32 world ray directions R @ (x, y, 1) of the pixels (planar)."""
        dirs = np.empty((3, self.height, self.width), dtype=np.float32)
        for k in range(3):
            np.add.outer(self._y_cam * R[k, 1] + R[k, 2], self._x_cam * R[k, 0], out=dirs[k])
        return dirs


def frame_rng(scene_seed: int, index: int) -> np.random.Generator:
    """The sensor-noise generator of frame `index` of a scene (independent of the layout and path)."""
    return np.random.default_rng([int(scene_seed), 1, int(index)])


def render_scene_iter(config: SynthConfig, seed: int, frames: int = 256, size: tuple[int, int] = (640, 480),
                      threads: int = 1, scene: Optional[Scene] = None):
    """Yield Render objects of scene `seed` along its camera path (see render_scene); `scene`: the
    already drawn `sample_scene(config, seed)`, if the caller needs it too."""
    if scene is None:
        scene = sample_scene(config, seed)
    renderer = SceneRenderer(scene, config, size[0], size[1], threads=threads)
    for i, T in enumerate(camera_path(config, seed, frames)):
        yield renderer.render(T, frame_rng(seed, i))


def render_scene(config: SynthConfig, seed: int, frames: int = 256, size: tuple[int, int] = (640, 480),
                 clean_depth: bool = False, threads: int = 1) -> list[RGBDFrame]:
    """Render `frames` views of scene `seed`: RGBDFrames with labels and T_world_cam (world = table frame).

    size is (width, height). The camera follows the config's trajectory (arc for target,
    independent random views for pretrain). clean_depth=True returns the depth before the sensor model.
    """
    return [r.to_frame(i, clean_depth) for i, r in
            enumerate(render_scene_iter(config, seed, frames, size, threads))]


def render_sequence(config: SynthConfig, seed: int, frames: int = 256, size: tuple[int, int] = (640, 480),
                    clean_depth: bool = False, threads: int = 1) -> InMemorySequence:
    """render_scene as an InMemorySequence (gt_poses = camera-to-world)."""
    return InMemorySequence(frames=render_scene(config, seed, frames, size, clean_depth, threads),
                            name=f"synth-{config.domain}-{seed}")


def render_pretrain_view(config: SynthConfig, seed: int, size: tuple[int, int] = (640, 480),
                         threads: int = 1) -> RGBDFrame:
    """One independent random view of a fresh scene drawn from `seed` (TOD-like training sample)."""
    scene = sample_scene(config, seed)
    T = random_views(config, np.random.default_rng([int(seed), 3]), 1)[0]
    r = SceneRenderer(scene, config, size[0], size[1], threads=threads).render(T, frame_rng(seed, 0))
    return r.to_frame(0)
