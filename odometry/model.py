"""`model`: KinectFusion-style frame-to-model tracking against a TSDF fused on the fly
(Open3D `t.pipelines.slam.Model`: VoxelBlockGrid integration + raycast)."""
from __future__ import annotations

import time
from typing import Optional, Sequence

import numpy as np

from mvss_geo.errors import ConfigError, TrackingError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.prep import prepare
from odometry.registry import register
from odometry.tracking import (LossCriteria, TrajectoryBuilder, initial_pose, input_problems, invalid, join_reasons,
                               orthonormalize)


@register("model")
class ModelTracking(PoseSource):
    """Frame-to-model tracking: each frame is registered against the raycast of the TSDF
    built from all previous frames, then fused into it.

    Args:
        voxel_size: TSDF voxel (m).
        trunc_multiplier: truncation distance in voxels.
        block_count: voxel blocks reserved (16^3 voxels each).
        method: "PointToPlane" (KinectFusion) or "Hybrid" (adds intensity; raycasts colour).
        criteria_iterations: iterations per pyramid level.
        downsample: run at 1/downsample resolution (K scaled).
        depth_max, depth_diff: depth clipping and correspondence distance (m).
        criteria: LossCriteria for tracking loss.
        raycast_offset_voxels: the raycast is rendered from the camera moved by this many voxels
            along each world axis. Open3D 0.20 raycasts the fused surface half a voxel (-0.5 per
            axis) away from where it integrated it (7-Scenes frame 0 fused alone at its pose: signed
            raycast-minus-input depth median +5.4 mm at 1 cm voxels, +9.3 mm at 2 cm; with the 0.5
            shift +0.3 / -0.6 mm; benchmarks/study_model_raycast.py); 0 = Open3D as is.

    `estimate` on a pair fuses frame b alone and tracks frame a against it.
    """

    def __init__(self, voxel_size: float = 0.01, trunc_multiplier: float = 8.0, block_count: int = 40000,
                 method: str = "PointToPlane", criteria_iterations: Sequence[int] = (10, 6, 3), downsample: int = 1,
                 depth_max: float = 3.0, depth_diff: float = 0.07, criteria: Optional[LossCriteria | dict] = None,
                 raycast_offset_voxels: float = 0.5):
        import open3d as o3d

        if method not in ("PointToPlane", "Hybrid", "Intensity"):
            raise ConfigError(f"model: unknown method {method!r}")
        self.voxel_size = float(voxel_size)
        self.trunc = float(trunc_multiplier)
        self.block_count = int(block_count)
        self.method = method
        self._method = getattr(o3d.t.pipelines.odometry.Method, method)
        self._criteria = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(int(c)) for c in criteria_iterations]
        self.downsample = int(downsample)
        self.depth_max = float(depth_max)
        self.depth_diff = float(depth_diff)
        self.criteria = LossCriteria(**criteria) if isinstance(criteria, dict) else (criteria or LossCriteria())
        self.raycast_offset_voxels = float(raycast_offset_voxels)
        self._o3d = o3d

    # ------------------------------------------------------------ helpers
    def _frames(self, h: int, w: int, K: np.ndarray):
        o3d = self._o3d
        dev = o3d.core.Device("CPU:0")
        Kt = o3d.core.Tensor(K)
        return o3d.t.pipelines.slam.Frame(h, w, Kt, dev), o3d.t.pipelines.slam.Frame(h, w, Kt, dev)

    def _set(self, frame_o3d, prep) -> None:
        o3d = self._o3d
        frame_o3d.set_data_from_image("depth", o3d.t.geometry.Image(np.ascontiguousarray(prep.depth_m)))
        frame_o3d.set_data_from_image(
            "color", o3d.t.geometry.Image(np.ascontiguousarray(prep.rgb, dtype=np.float32) * np.float32(1 / 255.0)))

    def _model(self, T_world_cam: np.ndarray):
        o3d = self._o3d
        return o3d.t.pipelines.slam.Model(self.voxel_size, 16, self.block_count, o3d.core.Tensor(T_world_cam),
                                          o3d.core.Device("CPU:0"))

    def _raycast(self, model, ray, index: int, T_world_cam: np.ndarray) -> None:
        """Render the model as seen from T_world_cam, compensating the raycast's voxel offset."""
        T = np.array(T_world_cam, dtype=np.float64)
        T[:3, 3] += self.raycast_offset_voxels * self.voxel_size
        model.update_frame_pose(index, self._o3d.core.Tensor(T))
        model.synthesize_model_frame(ray, 1.0, 0.1, self.depth_max, self.trunc, self.method != "PointToPlane")

    def _fuse_and_raycast(self, model, inp, ray, index: int, T_world_cam: np.ndarray) -> None:
        model.update_frame_pose(index, self._o3d.core.Tensor(np.asarray(T_world_cam, dtype=np.float64)))
        model.integrate(inp, 1.0, self.depth_max, self.trunc)
        self._raycast(model, ray, index, T_world_cam)

    def _track_one(self, model, inp, ray, gap: int, valid_fraction: float = 1.0) -> RelativePose:
        """Track `inp` against the raycast `ray` (rendered at the model's current pose): T_ray_inp."""
        try:
            res = model.track_frame_to_model(inp, ray, 1.0, self.depth_max, self.depth_diff, self._method,
                                             self._criteria)
        except RuntimeError as exc:
            return invalid(f"frame-to-model tracking failed: {str(exc).splitlines()[0][-120:]}")
        # Open3D's fitness is over all pixels: normalise by the share with valid depth
        fitness = float(res.fitness) / max(valid_fraction, 1e-6)
        rel = RelativePose(orthonormalize(res.transformation.numpy()), True, min(1.0, fitness))
        return self.criteria.check(rel, gap)

    # ------------------------------------------------------------ API
    def fused_raycast_depth(self, frame: RGBDFrame, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(input depth, raycast depth) at the working resolution: `frame` fused alone at T_world_cam
        and rendered back from the same pose (0 where the raycast sees nothing). A diagnostic of the
        fusion/raycast round trip (benchmarks/study_model_raycast.py)."""
        prep = prepare(frame, self.downsample, self.depth_max)
        T = np.asarray(T_world_cam, dtype=np.float64)
        with self._quiet():
            model = self._model(T)
            inp, ray = self._frames(*prep.depth_m.shape, prep.K)
            self._set(inp, prep)
            self._fuse_and_raycast(model, inp, ray, 0, T)
            rendered = ray.get_data_as_image("depth").as_tensor().numpy()[..., 0]
        return prep.depth_m, np.nan_to_num(rendered, nan=0.0)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        with self._quiet():
            return self._estimate(frame_a, frame_b, init_T_b_a)

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        with self._quiet():
            return self._track(sequence, progress)

    def _quiet(self):
        """Open3D's hash-map reallocation notices are not warnings for the user."""
        u = self._o3d.utility
        return u.VerbosityContextManager(u.VerbosityLevel.Error)

    def _estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        pa = prepare(frame_a, self.downsample, self.depth_max)
        pb = prepare(frame_b, self.downsample, self.depth_max)
        for f in (pa, pb):
            if f.valid_fraction < self.criteria.min_valid_fraction:
                return invalid(f"no valid depth in frame {f.name} ({f.valid_fraction * 100:.1f} %)")
        model = self._model(np.eye(4))
        inp, ray = self._frames(pb.depth_m.shape[0], pb.depth_m.shape[1], pb.K)
        self._set(inp, pb)
        self._fuse_and_raycast(model, inp, ray, 0, np.eye(4))
        if init_T_b_a is not None:
            # render the model where frame a is expected, track, and compose
            self._raycast(model, ray, 1, init_T_b_a)
        self._set(inp, pa)
        rel = self._track_one(model, inp, ray, 1, pa.valid_fraction)
        if rel.valid and init_T_b_a is not None:
            rel.T_b_a = orthonormalize(np.asarray(init_T_b_a) @ rel.T_b_a)
        return rel

    def _track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        from tqdm import tqdm

        out = TrajectoryBuilder(sequence)
        T0 = initial_pose(sequence)
        ts = np.asarray(sequence.timestamps, dtype=np.float64)
        model = None
        inp = ray = None
        prev = None
        T_last_good = T0
        T_prev = T0
        velocity = np.eye(4)
        last_good = 0
        for i in tqdm(range(len(sequence)), disable=not progress, desc=self.name, unit="frame"):
            t0 = time.perf_counter()
            cur = prepare(sequence[i], self.downsample, self.depth_max, index=i)
            block, warn = input_problems(prev, cur, ts[i - 1] if i else None, ts[i], self.criteria)
            prev = cur
            if i == 0:
                if block:
                    raise TrackingError(f"{sequence.name or sequence.path}: first frame {cur.name}: {block}")
                model = self._model(T0)
                inp, ray = self._frames(cur.depth_m.shape[0], cur.depth_m.shape[1], cur.K)
                self._set(inp, cur)
                self._fuse_and_raycast(model, inp, ray, 0, T0)
                out.add(T0, not warn, warn, (time.perf_counter() - t0) * 1000)
                continue
            pred = T_prev @ velocity
            if block:
                T_cur = pred
                out.add(T_cur, False, join_reasons(block, warn), (time.perf_counter() - t0) * 1000)
                T_prev = T_cur
                continue
            self._set(inp, cur)
            # The raycast `ray` shows the model from the last good pose; the tracker returns T_good_cur.
            rel = self._track_one(model, inp, ray, i - last_good, cur.valid_fraction)
            if rel.valid:
                T_cur = orthonormalize(T_last_good @ rel.T_b_a)
                if i - last_good == 1:
                    velocity = se3_inv(T_prev) @ T_cur
                self._fuse_and_raycast(model, inp, ray, i, T_cur)
                T_last_good, last_good = T_cur, i
                out.add(T_cur, not warn, warn, (time.perf_counter() - t0) * 1000)
            else:
                T_cur = pred
                out.add(T_cur, False, join_reasons(rel.reason, warn), (time.perf_counter() - t0) * 1000)
            T_prev = T_cur
        return out.build()
