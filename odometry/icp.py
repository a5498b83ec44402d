"""`icp`: Open3D point-to-plane or coloured ICP on voxel-downsampled depth clouds,
frame to frame or frame to a local model (the last few tracked frames, fused)."""
from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np

from mvss_geo.errors import ConfigError
from mvss_geo.geometry import se3_inv
from odometry.base import RelativePose
from odometry.prep import PreparedFrame
from odometry.registry import register
from odometry.tracking import FrameToFrameSource


@register("icp")
class ICPOdometry(FrameToFrameSource):
    """Multi-scale ICP (legacy `o3d.pipelines.registration`).

    Args:
        method: "point_to_plane" or "colored" (Park et al. 2017 coloured ICP).
        voxel_sizes: coarse-to-fine voxel sizes (m); correspondence distance 2 x voxel.
        iterations: ICP iterations per scale.
        local_model: register against the fused clouds of the last `local_frames`
            tracked frames (frame-to-local-model) instead of the previous frame.
        local_frames: size of the local model.
        downsample: image shrink before back-projection (K scaled).
        **kwargs: FrameToFrameSource options (depth_max, constant_velocity, criteria).

    Fitness is Open3D's inlier share of the source cloud at the finest scale.
    """

    def __init__(self, method: str = "point_to_plane", voxel_sizes: Sequence[float] = (0.04, 0.02),
                 iterations: Sequence[int] = (15, 10), local_model: bool = False, local_frames: int = 8,
                 downsample: int = 2, **kwargs):
        kwargs.setdefault("criteria", {"min_fitness": 0.3})
        super().__init__(downsample=downsample, **kwargs)
        import open3d as o3d

        if method not in ("point_to_plane", "colored"):
            raise ConfigError(f"icp: unknown method {method!r}; choose point_to_plane or colored")
        if len(voxel_sizes) != len(iterations):
            raise ConfigError(f"icp: {len(voxel_sizes)} voxel sizes but {len(iterations)} iteration counts")
        self.method = method
        self.voxel_sizes = tuple(float(v) for v in voxel_sizes)
        self.iterations = tuple(int(i) for i in iterations)
        self.local_model = bool(local_model)
        self.local_frames = int(local_frames)
        if method == "point_to_plane":
            self.geometry_voxel_m = self.voxel_sizes[-1]
        self._reg = o3d.pipelines.registration
        self._o3d = o3d

    def _icp(self, src_clouds, tgt_clouds, init: np.ndarray):
        reg = self._reg
        T = init
        res = None
        for (src, tgt), voxel, iters in zip(zip(src_clouds, tgt_clouds), self.voxel_sizes, self.iterations):
            crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
            if self.method == "colored":
                res = reg.registration_colored_icp(src, tgt, voxel * 2.0, T,
                                                   reg.TransformationEstimationForColoredICP(), crit)
            else:
                res = reg.registration_icp(src, tgt, voxel * 2.0, T, reg.TransformationEstimationPointToPlane(), crit)
            T = res.transformation
        info = reg.get_information_matrix_from_point_clouds(src_clouds[-1], tgt_clouds[-1],
                                                            self.voxel_sizes[-1] * 2.0, T)
        return np.asarray(T), float(res.fitness), np.asarray(info)

    def _clouds(self, f: PreparedFrame):
        """One cloud per scale, coarse levels made from the finest one."""
        color = self.method == "colored"
        finest = self.voxel_sizes[-1]
        return [f.cloud(v, with_color=color, source_voxel_m=None if v == finest else finest) for v in self.voxel_sizes]

    def _register_pair(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: np.ndarray) -> RelativePose:
        src, tgt = self._clouds(source), self._clouds(target)
        if min(len(c.points) for c in src + tgt) < 30:
            return RelativePose(np.full((4, 4), np.nan), False, reason="too few points after voxel downsampling")
        T, fitness, info = self._icp(src, tgt, init_T_target_source)
        return RelativePose(T, True, fitness, info)

    # -- frame-to-local-model hooks of the shared tracking loop
    def _reset(self) -> None:
        self._model = _LocalModel(self) if self.local_model else None

    def _on_tracked(self, frame: PreparedFrame, T_world_cam: np.ndarray) -> None:
        if self._model is not None:
            self._model.add(frame, T_world_cam)

    def _register(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: np.ndarray) -> RelativePose:
        model = getattr(self, "_model", None)
        if model is None or not model.items or model.items[-1][0] is not target:
            return self._register_pair(source, target, init_T_target_source)
        src = self._clouds(source)
        tgt = model.clouds_in(model.items[-1][1])
        T, fitness, info = self._icp(src, tgt, init_T_target_source)
        return RelativePose(T, True, fitness, info)


class _LocalModel:
    """Clouds of the last n tracked frames with their world poses, fused on demand per scale."""

    def __init__(self, icp: ICPOdometry):
        self.icp = icp
        self.items: deque = deque(maxlen=icp.local_frames)

    def add(self, frame: PreparedFrame, T_world_cam: np.ndarray) -> None:
        self.items.append((frame, T_world_cam))

    def clouds_in(self, T_world_ref: np.ndarray):
        """Fused clouds (one per scale) expressed in the camera frame `T_world_ref`."""
        o3d = self.icp._o3d
        out = []
        T_ref_world = se3_inv(T_world_ref)
        for k, voxel in enumerate(self.icp.voxel_sizes):
            fused = o3d.geometry.PointCloud()
            for frame, T in self.items:
                c = o3d.geometry.PointCloud(self.icp._clouds(frame)[k])
                c.transform(T_ref_world @ T)
                fused += c
            out.append(fused.voxel_down_sample(voxel) if len(self.items) > 1 else fused)
        return out
