"""`posegraph` (default backend): a GTSAM pose graph over a frame-to-frame front end.

Edges: consecutive frames (i-1 -> i) and keyframe edges (previous keyframe -> new
keyframe, registered at full resolution). Each edge carries the front end's
information matrix, normalised to a chosen translation sigma, under a robust Huber
loss. Optimised online with iSAM2 after every frame and finally with
Levenberg-Marquardt.

Conventions: Open3D's T maps source into target (T_b_a for source a, target b);
GTSAM's BetweenFactor(X(a), X(b), T_ab) expects T_a_b = inv(T_b_a). Open3D's
6x6 information is for a left perturbation of T_b_a, [rotation, translation]
order, which is the same quadratic form as GTSAM's right perturbation of T_a_b
(the two perturbations differ only in sign): it is used unchanged.
"""
from __future__ import annotations

import logging
import time
from typing import Optional

import numpy as np

from mvss_geo.errors import ConfigError, TrackingError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.registry import create, register
from odometry.tracking import (MOTION_REASON, FrameToFrameSource, TrajectoryBuilder, confirmed_jump, initial_pose,
                               input_problems, invalid, join_reasons, motion_disagreement, orthonormalize)

log = logging.getLogger(__name__)

#: consecutive edges at 320x240, every 2nd source pixel at the finest level (a quarter of its cost; no
#: measured loss on the kitchen, tote and synthetic sequences, docs/odometry.md)
DEFAULT_FRONTEND = {"downsample": 2, "source_stride": 2}
#: keyframe edges at full resolution (merged over the front end's options), where the drift is decided
DEFAULT_KEYFRAME_FRONTEND = {"downsample": 1}


@register("posegraph")
class PoseGraph(PoseSource):
    """Pose graph over any pairwise backend.

    Args:
        frontend: name of a FrameToFrameSource backend ("rgbd", "icp").
        frontend_options: its options (default for rgbd: downsample=2, i.e. 320x240 for VGA input).
        keyframe_every: a keyframe every k frames, registered against the previous keyframe.
        sigma_t_m: translation sigma an edge's information is normalised to (per edge).
        keyframe_sigma_scale: keyframe edges get sigma_t_m times this (consecutive edges spanning g
            frames get sqrt(g) times it).
        huber_k: robust kernel width (whitened units).
        final_lm: run a final Levenberg-Marquardt over the whole graph.
        keyframe_frontend_options: options of a second instance of the front end used for the
            keyframe edges only (e.g. {"downsample": 1}: full resolution every k-th frame,
            where the drift is decided, at 1/k of its cost); None = the front end itself.
    """

    def __init__(self, frontend: str = "rgbd", frontend_options: Optional[dict] = None, keyframe_every: int = 4,
                 sigma_t_m: float = 0.003, huber_k: float = 3.0, final_lm: bool = True,
                 keyframe_frontend_options: Optional[dict] = DEFAULT_KEYFRAME_FRONTEND,
                 keyframe_sigma_scale: float = 1.0):
        if frontend == "posegraph":
            raise ConfigError("posegraph: the front end cannot be posegraph itself")
        opts = dict(DEFAULT_FRONTEND if frontend_options is None and frontend == "rgbd" else (frontend_options or {}))
        self.frontend = create(frontend, **opts)
        if not isinstance(self.frontend, FrameToFrameSource):
            raise ConfigError(f"posegraph: front end {frontend!r} is not a pairwise (frame-to-frame) backend")
        self.kf_frontend = self.frontend
        kf_opts = {**opts, **(keyframe_frontend_options or {})}
        if kf_opts != opts:
            self.kf_frontend = create(frontend, **kf_opts)
        if keyframe_every < 2:
            raise ConfigError(f"posegraph: keyframe_every must be >= 2, got {keyframe_every}")
        self.keyframe_every = int(keyframe_every)
        self.sigma_t_m = float(sigma_t_m)
        self.huber_k = float(huber_k)
        self.final_lm = bool(final_lm)
        if not keyframe_sigma_scale > 0:
            raise ConfigError(f"posegraph: keyframe_sigma_scale must be > 0, got {keyframe_sigma_scale}")
        self.keyframe_sigma_scale = float(keyframe_sigma_scale)
        #: edges of the last `track` call: (a, b, kind) with kind in {"seq", "key", "weak"}
        self.edges: list[tuple[int, int, str]] = []

    # ------------------------------------------------------------ pairwise
    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        """A single pair has no graph: this is the front end's estimate."""
        return self.frontend.estimate(frame_a, frame_b, init_T_b_a)

    # ------------------------------------------------------------ noise
    def _noise(self, rel: RelativePose, scale: float = 1.0):
        import gtsam

        info = rel.information
        sigma = self.sigma_t_m * scale / np.sqrt(max(rel.fitness, 0.1) if np.isfinite(rel.fitness) else 1.0)
        if info is not None and np.all(np.isfinite(info)) and np.trace(info[3:, 3:]) > 0:
            info = 0.5 * (info + info.T)
            info_n = info * (3.0 / np.trace(info[3:, 3:])) / sigma**2
            w = np.linalg.eigvalsh(info_n)
            if w.min() > 1e-9 * w.max():
                base = gtsam.noiseModel.Gaussian.Information(info_n)
            else:
                base = None
        else:
            base = None
        if base is None:
            base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma * 2] * 3 + [sigma] * 3))
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.huber_k), base)

    # ------------------------------------------------------------ tracking
    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        import gtsam
        from gtsam.symbol_shorthand import X
        from tqdm import tqdm

        fe = self.frontend
        kfe = self.kf_frontend
        crit = fe.criteria
        n = len(sequence)
        out = TrajectoryBuilder(sequence)
        timestamps = np.asarray(sequence.timestamps, dtype=np.float64)
        T0 = initial_pose(sequence)
        isam = gtsam.ISAM2(gtsam.ISAM2Params())
        all_factors = gtsam.NonlinearFactorGraph()
        self.edges = []
        est: list[np.ndarray] = []  # current estimate of every pose (online)
        keyframes: list[int] = []
        kept: dict[int, object] = {}  # the latest keyframe, prepared for the keyframe front end
        good_idx, good_frame = 0, None
        last_idx, last_frame = None, None
        prev_frame = None
        velocity = np.eye(4)
        suspect = None  # measured pose of the last frame the motion check rejected (until a frame is tracked)

        def add(graph_new, a: int, b: int, T_b_a: np.ndarray, noise, kind: str) -> None:
            f = gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(se3_inv(T_b_a)), noise)
            graph_new.add(f)
            all_factors.add(f)
            self.edges.append((a, b, kind))

        for i in tqdm(range(n), disable=not progress, desc=self.name, unit="frame"):
            t0 = time.perf_counter()
            frame = sequence[i]
            cur = fe.prepare(frame, i)
            block, warn = input_problems(prev_frame, cur, timestamps[i - 1] if i else None, timestamps[i], crit)
            prev_frame = cur
            new = gtsam.NonlinearFactorGraph()
            values = gtsam.Values()
            if i == 0:
                if block:
                    raise TrackingError(f"{sequence.name or sequence.path}: first frame {cur.name}: {block}")
                prior = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-6))
                f = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(T0), prior)
                new.add(f)
                all_factors.add(f)
                values.insert(X(0), gtsam.Pose3(T0))
                est.append(T0)
                keyframes.append(0)
                kept[0] = cur if kfe is fe else kfe.prepare(frame, 0)
                good_frame = last_frame = cur
                last_idx = 0
                isam.update(new, values)
                out.add(T0, not warn, warn, (time.perf_counter() - t0) * 1000)
                continue

            pred = est[-1] @ velocity if fe.constant_velocity else est[-1]
            n_edges = len(self.edges)
            reason = block
            if not block:
                gap = i - good_idx
                rel = fe.register(cur, good_frame, se3_inv(est[good_idx]) @ pred, gap=gap)
                ref = good_idx
                confirm = None
                if rel.valid and fe.constant_velocity:
                    T_cur = orthonormalize(est[ref] @ rel.T_b_a)
                    why = motion_disagreement(pred, T_cur, gap, crit)
                    if why and suspect is not None:
                        confirm = fe.register(cur, last_frame, se3_inv(suspect) @ T_cur, gap=i - last_idx)
                    if why and not confirmed_jump(T_cur, suspect, confirm or invalid("")):
                        rel, measured = RelativePose(rel.T_b_a, False, rel.fitness, rel.information, why), T_cur
                if not rel.valid and last_idx not in (good_idx, None) and not rel.reason.startswith(MOTION_REASON):
                    # re-anchor on the latest (flagged) frame after a real jump
                    rel2 = fe.register(cur, last_frame, se3_inv(est[last_idx]) @ pred, gap=i - last_idx)
                    if rel2.valid and not (fe.constant_velocity and motion_disagreement(
                            pred, orthonormalize(est[last_idx] @ rel2.T_b_a), gap, crit)):
                        rel, ref = rel2, last_idx
                if rel.valid:
                    T_cur = orthonormalize(est[ref] @ rel.T_b_a)
                    add(new, i, ref, rel.T_b_a, self._noise(rel, np.sqrt(i - ref)), "seq")
                    if confirm is not None and confirm.valid:  # the confirmed jump: tie the frame before too
                        add(new, i, last_idx, confirm.T_b_a, self._noise(confirm), "seq")
                    suspect = None
                else:
                    reason = rel.reason
                    suspect = measured if rel.reason.startswith(MOTION_REASON) else None
                last_idx, last_frame = i, cur
            if reason:
                # No measurement: keep the prediction, tie the node with a weak motion prior, flag it.
                T_cur = pred
                weak = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 0.5))
                add(new, i, i - 1, se3_inv(est[-1]) @ T_cur, weak, "weak")
            else:
                velocity = se3_inv(est[-1]) @ T_cur if i - good_idx == 1 else velocity
                good_idx, good_frame = i, cur
                kf = keyframes[-1]
                if i - kf >= self.keyframe_every:
                    cur_kf = cur if kfe is fe else kfe.prepare(frame, i)
                    if kf != i - 1:
                        rk = kfe.register(cur_kf, kept[kf], se3_inv(est[kf]) @ T_cur, gap=i - kf)
                        if rk.valid:
                            add(new, i, kf, rk.T_b_a, self._noise(rk, self.keyframe_sigma_scale), "key")
                    keyframes.append(i)
                    kept = {i: cur_kf}  # only the latest keyframe is an edge target
            values.insert(X(i), gtsam.Pose3(T_cur))
            est.append(T_cur)
            isam.update(new, values)
            res = isam.calculateEstimate()
            if any(k == "key" for (_, _, k) in self.edges[n_edges:]):
                est = [res.atPose3(X(j)).matrix() for j in range(i + 1)]
            else:
                est[-1] = res.atPose3(X(i)).matrix()
            valid = not reason and not warn
            out.add(est[-1], valid, join_reasons(reason, warn), (time.perf_counter() - t0) * 1000)

        if self.final_lm and n > 1:
            t0 = time.perf_counter()
            initial = gtsam.Values()
            res = isam.calculateEstimate()
            for j in range(n):
                initial.insert(X(j), res.atPose3(X(j)))
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(50)
            result = gtsam.LevenbergMarquardtOptimizer(all_factors, initial, params).optimize()
            out.T = [orthonormalize(result.atPose3(X(j)).matrix()) for j in range(n)]
            out.ms[-1] += (time.perf_counter() - t0) * 1000
        else:
            res = isam.calculateEstimate()
            out.T = [orthonormalize(res.atPose3(X(j)).matrix()) for j in range(n)]
        log.info("posegraph: %d frames, %d edges (%d keyframe)", n, len(self.edges),
                 sum(1 for e in self.edges if e[2] == "key"))
        return out.build()
