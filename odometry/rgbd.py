"""`rgbd`: Open3D tensor multi-scale RGB-D odometry (Hybrid by default), frame to frame."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from mvss_geo.errors import ConfigError
from odometry.base import RelativePose
from odometry.prep import PreparedFrame
from odometry.pyramid import register_multiscale
from odometry.registry import register
from odometry.tracking import FrameToFrameSource, projective_fitness

METHODS = ("Hybrid", "Intensity", "PointToPlane")


def _per_level(name: str, value, default: list[int], n_lv: int, finest_only: bool) -> list[int]:
    """One integer >= 1 per pyramid level (coarsest first) from None (default), a number (every level,
    or with finest_only the finest level and 1 elsewhere) or a sequence."""
    if value is None:
        out = list(default)
    elif np.isscalar(value):
        out = [1] * (n_lv - 1) + [int(value)] if finest_only else [int(value)] * n_lv
    else:
        out = [int(v) for v in value]
    if len(out) != n_lv or min(out) < 1:
        raise ConfigError(f"rgbd: {name} needs one value >= 1 per level ({n_lv}), got {value!r}")
    return out


@register("rgbd")
class RGBDOdometry(FrameToFrameSource):
    """Dense photometric + geometric odometry with Open3D's tensor kernels.

    engine "pyramid" (default): per-frame pyramids built once (odometry.pyramid), the
    one-iteration kernels driven level by level, target images upsampled for a sub-pixel
    lookup (Open3D's kernels read the NEAREST target pixel: ~1 mm / 0.1 deg bias per pair on
    exact data, centimetres of drift along a smooth synthetic arc). engine
    "open3d": `rgbd_odometry_multi_scale` as is (the benchmark's baseline).

    Args:
        method: "Hybrid" (depth + intensity), "Intensity" or "PointToPlane" (always engine open3d:
            its residual is continuous, nothing to gain).
        criteria_iterations: iterations per pyramid level, COARSEST FIRST (a coarse iteration costs
            ~1/4 of a fine one). Open3D's default (10, 5, 3) stops early at the finest level (paths
            ~5 % short); fewer coarse iterations cost the tote, whose steps are larger.
        engine: "pyramid" or "open3d" (see above).
        target_upsample: per level (coarsest first), the factor by which the target's images are
            bilinearly upsampled; None = x4 at the finest level, x2 at the next, x1 above. Finest x2:
            0.40 mm, x4: 0.17 mm per synthetic pair (Open3D 1.01 mm).
        source_stride: per level, use every n-th source pixel (row and column; exact subset of the
            measurements); a number = the finest level only. 2 at the finest level quarters its cost
            with no measured loss (kitchen, tote, synthetic); 2 at the next level cost the tote.
        convergence: (m, rad): a level stops when an iteration moves the pose by less than both
            (0 = run every iteration, as Open3D's loop in practice does).
        intensity_weight: weight of the Hybrid's intensity term relative to Open3D's (grey and its
            Huber delta scaled by its square root); see docs/odometry.md for why 1.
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
                 information_stride: int = 2, engine: str = "pyramid", target_upsample: Optional[Sequence[int] | int] = None,
                 convergence: Sequence[float] = (0.0, 0.0), source_stride: Optional[Sequence[int] | int] = None,
                 intensity_weight: float = 1.0, **kwargs):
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
        if engine not in ("pyramid", "open3d"):
            raise ConfigError(f"rgbd: engine must be 'pyramid' or 'open3d', got {engine!r}")
        if method == "PointToPlane":
            engine = "open3d"  # its projective point-to-plane residual is continuous: nothing to gain
        n_lv = len(self.criteria_iterations)
        # finest level x4, the next x2, coarser as they are; one number = every level
        ups = _per_level("target_upsample", target_upsample, ([1] * n_lv + [2, 4])[-n_lv:], n_lv, finest_only=False)
        # one number = the finest level only
        strides = _per_level("source_stride", source_stride, [1] * n_lv, n_lv, finest_only=True)
        if engine == "open3d":  # Open3D's own loop: no sub-pixel target, every source pixel
            ups = strides = [1] * n_lv
        self.engine = engine
        self.target_upsample = tuple(ups)
        self.source_stride = tuple(strides)
        self.depth_outlier_trunc = float(depth_outlier_trunc)
        self.depth_huber_delta = float(depth_huber_delta)
        self.intensity_huber_delta = float(intensity_huber_delta)
        self.convergence = (float(convergence[0]), float(convergence[1]))
        if intensity_weight <= 0 or (engine == "open3d" and intensity_weight != 1.0):
            raise ConfigError(f"rgbd: intensity_weight must be > 0 (pyramid engine only), got {intensity_weight}")
        self.intensity_weight = float(intensity_weight)

    def _register(self, source: PreparedFrame, target: PreparedFrame, init_T_target_source: np.ndarray) -> RelativePose:
        if self.engine == "pyramid":
            n_lv = len(self.criteria_iterations)
            diff = 2.0 * self.depth_outlier_trunc  # as Open3D's own pyramid
            w = np.sqrt(self.intensity_weight)  # grey scaled by sqrt(w): the intensity term weighs w
            T, _ = register_multiscale(
                source.pyramid(n_lv, self.depth_max, diff, w), target.pyramid(n_lv, self.depth_max, diff, w),
                init_T_target_source, self.criteria_iterations, self.method, self.target_upsample, self.source_stride,
                self.depth_outlier_trunc, self.depth_huber_delta, self.intensity_huber_delta * w, *self.convergence)
            T_t = None
        else:
            init = self._o3c.Tensor(np.ascontiguousarray(init_T_target_source))
            res = self._od.rgbd_odometry_multi_scale(
                source.rgbd_t(), target.rgbd_t(), source.K_t(), init, 1.0, self.depth_max,
                self._criteria, self._method, self._params)
            T_t = res.transformation
            T = T_t.numpy().astype(np.float64)
        fitness = projective_fitness(source.points(self._fit_stride), T, target) if np.all(np.isfinite(T)) else 0.0
        info = None
        if self.information and self._information_needed and np.all(np.isfinite(T)):
            if self.information_stride > 1:
                (sd, sK), (td, _) = source.depth_t_sub(self.information_stride), target.depth_t_sub(self.information_stride)
            else:
                sd, td, sK = source.rgbd_t().depth, target.rgbd_t().depth, source.K_t()
            if T_t is None:
                T_t = self._o3c.Tensor(np.ascontiguousarray(T))
            info = self._od.compute_odometry_information_matrix(
                sd, td, sK, T_t, self.information_dist_m, 1.0, self.depth_max).numpy().astype(np.float64)
        return RelativePose(T, True, fitness, info)
