"""`rgbd`: Open3D tensor multi-scale RGB-D odometry (Hybrid by default), frame to frame."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mvss_geo.errors import ConfigError
from odometry.base import RelativePose
from odometry.prep import PreparedFrame
from odometry.registry import register
from odometry.tracking import FrameToFrameSource, projective_fitness

METHODS = ("Hybrid", "Intensity", "PointToPlane")


@register("rgbd")
class RGBDOdometry(FrameToFrameSource):
    """Dense photometric + geometric odometry (`o3d.t.pipelines.odometry.rgbd_odometry_multi_scale`).

    Args:
        method: "Hybrid" (depth + intensity), "Intensity" or "PointToPlane".
        criteria_iterations: iterations per pyramid level, COARSEST FIRST (measured at
            320x240: 20 iterations on the first entry cost ~1/4 of 20 on the last). Open3D's default (10, 5, 3) stops early at the finest
            level: the path comes out ~5 % short (REFERENCE 6). Fewer coarse iterations, e.g.
            (6, 6, 5), cost ~1/3 less but broke the Intensity pair test and `posegraph` on the
            tote (1.6 against 0.9 cm): not used.
        downsample: run at 1/downsample resolution (K scaled); 2 = 320x240 for VGA input.
        depth_max: clip depth beyond this (m).
        depth_outlier_trunc, depth_huber_delta, intensity_huber_delta: Open3D loss parameters.
        information: compute the 6x6 information matrix of each estimate (needed by `posegraph`).
        information_dist_m: correspondence distance for the information matrix.
        information_stride: compute it on every n-th pixel (row and column) of the depth
            (posegraph normalises its scale away; 2 = a quarter of the cost). Not computed at all
            inside this backend's own `track`, which does not use it.
        **kwargs: FrameToFrameSource options (constant_velocity, criteria).

    Fitness is projective (odometry.tracking.projective_fitness): the share of the
    source's valid pixels that land on target depth within 3 cm. Open3D's own
    fitness counts inliers over all pixels and came out at 0.01 for a correct
    estimate on the sparse tote depth, so it cannot be thresholded.
    """

    def __init__(self, method: str = "Hybrid", criteria_iterations: Sequence[int] = (20, 10, 5), downsample: int = 1,
                 depth_max: float = 3.0, depth_outlier_trunc: float = 0.07, depth_huber_delta: float = 0.05,
                 intensity_huber_delta: float = 0.1, information: bool = True, information_dist_m: float = 0.02,
                 information_stride: int = 2, **kwargs):
        super().__init__(downsample=downsample, depth_max=depth_max, **kwargs)
        import open3d as o3d

        od = o3d.t.pipelines.odometry
        if method not in METHODS:
            raise ConfigError(f"rgbd: unknown method {method!r}; choose one of {', '.join(METHODS)}")
        self.method = method
        self._method = getattr(od.Method, method)
        self.criteria_iterations = tuple(int(c) for c in criteria_iterations)
        self._criteria = [od.OdometryConvergenceCriteria(c) for c in self.criteria_iterations]
        self._params = od.OdometryLossParams(depth_outlier_trunc, depth_huber_delta, intensity_huber_delta)
        self.information = bool(information)
        self.information_dist_m = float(information_dist_m)
        self.information_stride = max(1, int(information_stride))
        self._od = od
        self._fit_stride = 4 if self.downsample == 1 else 2
        self._o3c = o3d.core

    def _register(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: np.ndarray) -> RelativePose:
        init = self._o3c.Tensor(np.ascontiguousarray(init_T_target_source))
        res = self._od.rgbd_odometry_multi_scale(
            source.rgbd_t(), target.rgbd_t(), source.K_t(), init, 1.0, self.depth_max,
            self._criteria, self._method, self._params)
        T = res.transformation.numpy().astype(np.float64)
        fitness = projective_fitness(source.points(self._fit_stride), T, target) if np.all(np.isfinite(T)) else 0.0
        info = None
        if self.information and self._information_needed and np.all(np.isfinite(T)):
            if self.information_stride > 1:
                (sd, sK), (td, _) = source.depth_t_sub(self.information_stride), target.depth_t_sub(self.information_stride)
            else:
                sd, td, sK = source.rgbd_t().depth, target.rgbd_t().depth, source.K_t()
            info = self._od.compute_odometry_information_matrix(
                sd, td, sK, res.transformation, self.information_dist_m, 1.0, self.depth_max).numpy().astype(np.float64)
        return RelativePose(T, True, fitness, info)
