"""`fusion`: late fusion of several pose sources in one GTSAM pose graph.

Each source tracks the whole sequence on its own. Its relative pose between each two
consecutive frames it marked reliable (across the frames it flagged) becomes a
between-factor of one graph, with isotropic sigmas (`sigma_r_rad`, `sigma_t_m`) times
the source's scale, under a Huber kernel; the graph is optimised once
(Levenberg-Marquardt). Where the sources agree on which frames are reliable, this is
a weighted average of their frame-to-frame motions; longer edges of the same
trajectories add nothing (measured: docs/odometry.md).

Why: sources that fail differently average out. On the 7-Scenes kitchen the
photometric graph (`posegraph` with Intensity edges) turns 9-13 % less than the
reference while the depth-only frame-to-model tracker (`model`) turns with it but
slides sideways over a few hundred frames; fused, each holds what the other lets go
(docs/odometry.md). The cost is the sum of the sources' costs.
"""
from __future__ import annotations

import logging
import time
from typing import Optional, Sequence

import numpy as np

from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import relative_pose
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.registry import create, register
from odometry.tracking import orthonormalize

log = logging.getLogger(__name__)

INTENSITY_GRAPH = {"frontend_options": {"downsample": 2, "source_stride": 2, "method": "Intensity"}}
#: (backend, options, sigma scale): the Intensity graph, and the frame-to-model tracker at 320x240 (more
#: accurate alone than at 640x480 on every sequence measured, and 3x cheaper) at 2x its sigmas: the scale
#: with the lowest mean and no sequence worse than the baseline over every real window and synthetic
#: sequence measured (benchmarks/study_fusion_weights.py, docs/odometry.md)
DEFAULT_SOURCES = (("posegraph", INTENSITY_GRAPH, 1.0), ("model", {"downsample": 2}, 2.0))
#: sigma of a source's edge where it gives none between consecutive frames (keeps the graph connected)
WEAK_SIGMA = 0.5


@register("fusion")
class FusedTracking(PoseSource):
    """Late fusion of several pose sources' trajectories.

    Args:
        sources: (backend name, options, sigma scale) per source; the first one also answers
            `estimate` and initialises the graph.
        sigma_t_m / sigma_r_rad: sigmas of an edge of scale 1 (m, rad).
        huber_k: Huber kernel width (whitened units).
        max_bridge: a source's edge may skip frames it flagged when it spans at most this many
            frames (a repeated or empty frame); after a longer loss its later poses are joined to the
            earlier ones only through the other sources.
    """

    def __init__(self, sources: Sequence = DEFAULT_SOURCES, sigma_t_m: float = 0.003, sigma_r_rad: float = 0.002,
                 huber_k: float = 3.0, max_bridge: int = 3):
        if not (sigma_t_m > 0 and sigma_r_rad > 0):
            raise ConfigError(f"fusion: sigmas must be > 0, got {sigma_t_m}, {sigma_r_rad}")
        if max_bridge < 1:
            raise ConfigError(f"fusion: max_bridge must be >= 1, got {max_bridge}")
        parsed = []
        for spec in sources:
            if not isinstance(spec, (list, tuple)) or len(spec) != 3:
                raise ConfigError(f"fusion: a source is [backend, options, sigma scale], got {spec!r}")
            name, options, scale = spec
            if name == "fusion":
                raise ConfigError("fusion: a source cannot be fusion itself")
            if not float(scale) > 0:
                raise ConfigError(f"fusion: sigma scale of {name!r} must be > 0, got {scale!r}")
            parsed.append((create(str(name), **dict(options or {})), float(scale)))
        if not parsed:
            raise ConfigError("fusion: give at least one source")
        self.sources = parsed
        self.sigma_t_m = float(sigma_t_m)
        self.sigma_r_rad = float(sigma_r_rad)
        self.huber_k = float(huber_k)
        self.max_bridge = int(max_bridge)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        return self.sources[0][0].estimate(frame_a, frame_b, init_T_b_a)

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        trajectories = [src.track(sequence, progress) for src, _ in self.sources]
        t0 = time.perf_counter()
        T, spanned = self.fuse([tr.T_world_cam for tr in trajectories], [tr.valid for tr in trajectories],
                              [scale for _, scale in self.sources])
        first = trajectories[0]
        measured = np.logical_or.reduce([tr.valid for tr in trajectories])
        reasons = []
        for i in range(len(T)):
            if not measured[i]:
                reasons.append("; ".join(f"{src.name}: {tr.reasons[i]}" for (src, _), tr in zip(self.sources, trajectories)))
            elif i and not spanned[i - 1]:
                reasons.append("no source links this frame to the previous ones (all lost in between)")
            else:
                reasons.append("")
        ms = np.sum([tr.ms_per_frame for tr in trajectories], axis=0)
        ms[-1] += (time.perf_counter() - t0) * 1000
        return Trajectory(T_world_cam=T, timestamps=first.timestamps, valid=np.array([not r for r in reasons]),
                          reasons=reasons, frame_names=first.frame_names, ms_per_frame=ms)

    def fuse(self, poses: Sequence[np.ndarray], valid: Sequence[np.ndarray],
             scales: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """One trajectory (N x 4 x 4, camera-to-world, in the first one's world frame) from several,
        and per step i -> i+1 (N-1) whether some source's edge spans it (False: only the weak link)."""
        import gtsam
        from gtsam.symbol_shorthand import X

        n = len(poses[0])
        if any(len(p) != n for p in poses):
            raise ConfigError("fusion: the sources returned trajectories of different lengths")
        graph = gtsam.NonlinearFactorGraph()
        initial = gtsam.Values()
        for i in range(n):
            initial.insert(X(i), gtsam.Pose3(orthonormalize(poses[0][i])))
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(orthonormalize(poses[0][0])),
                                         gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        spanned = np.zeros(max(n - 1, 0), dtype=bool)  # i -> i+1 lies inside some source's edge
        covered = np.zeros(n, dtype=bool)  # some source marked frame i reliable
        for P, ok, scale in zip(poses, valid, scales):
            P = np.asarray(P, dtype=np.float64)
            sigmas = scale * np.array([self.sigma_r_rad] * 3 + [self.sigma_t_m] * 3)
            reliable = np.flatnonzero(np.asarray(ok, dtype=bool))
            covered[reliable] = True
            for i, j in zip(reliable[:-1], reliable[1:]):
                if j - i > self.max_bridge:
                    continue  # re-acquired after a real loss: its pose relative to before is not a measurement
                # across flagged frames (a repeated or empty frame) the step is trusted less: gap x the sigmas
                noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.huber_k),
                                                       gtsam.noiseModel.Diagonal.Sigmas((j - i) * sigmas))
                graph.add(gtsam.BetweenFactorPose3(X(i), X(j), gtsam.Pose3(orthonormalize(relative_pose(P[j], P[i]))), noise))
                spanned[i:j] = True
        # frames no source measured, and gaps no source bridges: the first source's own steps,
        # weakly, so that every frame is placed and the graph stays connected
        weak = gtsam.noiseModel.Isotropic.Sigma(6, WEAK_SIGMA)
        needs_weak = ~spanned
        needs_weak[~covered[:-1]] = True
        needs_weak[~covered[1:]] = True
        for i in np.flatnonzero(needs_weak):
            T_i_j = orthonormalize(relative_pose(poses[0][i + 1], poses[0][i]))
            graph.add(gtsam.BetweenFactorPose3(X(i), X(i + 1), gtsam.Pose3(T_i_j), weak))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(100)
        result = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
        log.info("fusion: %d frames, %d factors from %d sources", n, graph.size(), len(poses))
        return np.stack([orthonormalize(result.atPose3(X(i)).matrix()) for i in range(n)]), spanned
