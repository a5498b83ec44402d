"""`posegraph` (default backend): a GTSAM pose graph over a frame-to-frame front end.

Edges: consecutive frames (i-1 -> i), keyframe edges (previous keyframe -> new
keyframe, optionally every frame -> its keyframe), and loop-closure candidates
(older keyframes near the new one in the current estimate). Each edge carries the
front end's information matrix, normalised to a chosen translation sigma, under
a robust Huber (sequential, keyframe) or Cauchy (loop) loss. Optimised online
with iSAM2 after every frame and finally with Levenberg-Marquardt.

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
from mvss_geo.geometry import pose_difference, se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory
from odometry.registry import create, register
from odometry.tracking import (MOTION_REASON, FrameToFrameSource, TrajectoryBuilder, confirmed_jump, initial_pose,
                               input_problems, invalid, motion_disagreement, orthonormalize)

log = logging.getLogger(__name__)

#: consecutive edges at 320x240 with rgbd's (20, 10, 5) iterations (coarsest first). Fewer
#: coarse iterations would save ~1/3 of the registration time and kept kitchen 0-149
#: (posegraph 1.61 cm with (6, 6, 5) against 1.63 cm) but not the tote: 1.64 cm with (6, 6, 5),
#: 2.06 with (10, 10, 5), 1.11 with (20, 5, 5) against 0.90-0.96 cm (old Open3D loop). With the
#: pyramid engine (x4 sub-pixel target), source stride 2 at the finest level: ~1/4 of its cost,
#: kitchen / tote / synthetic unchanged (2.54 / 0.66 / 0.44 cm for rgbd alone).
DEFAULT_FRONTEND = {"downsample": 2, "source_stride": 2}
#: keyframe edges at full resolution (merged over the front end's options: stride 2 at the finest
#: level, x4 target): 7-Scenes 0-299 2.36 cm against 2.92 with 320x240 keyframe edges (pyramid
#: engine; 2.4 / 2.8 with the old loop), for 1/keyframe_every of a full-resolution registration per
#: frame. Cheaper keyframe settings cost the tote: (5,5,5) iterations with a x2 target 0.82 cm, stride
#: 2 / x2 at every level 1.24 cm, against 0.42-0.62.
DEFAULT_KEYFRAME_FRONTEND = {"downsample": 1}


@register("posegraph")
class PoseGraph(PoseSource):
    """Pose graph over any pairwise backend.

    Args:
        frontend: name of a FrameToFrameSource backend ("rgbd", "icp").
        frontend_options: its options (default for rgbd: downsample=2, i.e. 320x240 for VGA input).
        keyframe_every: a keyframe every k frames. 4 (was 5 with the old front end): kitchen 0-299
            2.10 against 2.35 cm, its first half 1.48 against 1.56 (0.49 / 0.52 x the baseline),
            second half 1.22 / 1.27, synthetic 1.3 / 1.1 mm; the tote 1.00 against 0.62 cm (0.19 /
            0.12 x); every 3: kitchen 2.03, tote 1.05, 15 % slower.
        keyframe_window: a new keyframe is registered against this many previous keyframes
            (edges k, 2k, ... frames long: they bound the drift of the consecutive chain).
        frame_to_keyframe: also register every frame against the current keyframe (twice the cost).
        loop_closure: look for loop edges against older keyframes.
        loop_radius_m / loop_angle_rad: candidate search radius in the current estimate.
        loop_min_gap: frames between a keyframe and its loop candidates.
        max_loop_candidates: registrations tried per new keyframe.
        sigma_t_m: translation sigma an edge's information is normalised to (per edge).
        keyframe_sigma_scale: keyframe edges get sigma_t_m times this (consecutive edges spanning g
            frames get sqrt(g) times it).
        huber_k / cauchy_k: robust kernel widths (whitened units).
        final_lm: run a final Levenberg-Marquardt over the whole graph.
        anchor: optional second, drift-poor tracker run on every frame ("kiss": KISS-ICP with
            its local map); its relative pose between consecutive keyframes is added as an
            edge with sigmas anchor_sigma_t_m / anchor_sigma_r_rad (Huber).
        keyframe_frontend_options: options of a second instance of the front end used for the
            keyframe edges only (e.g. {"downsample": 1}: full resolution every k-th frame,
            where the drift is decided, at 1/k of its cost); None = the front end itself.
        anchor_options: options of the anchor backend (default for kiss: pixel_stride=1, on
            the front end's working resolution).
    """

    def __init__(self, frontend: str = "rgbd", frontend_options: Optional[dict] = None, keyframe_every: int = 4,
                 keyframe_window: int = 1, frame_to_keyframe: bool = False, loop_closure: bool = False, loop_radius_m: float = 0.3,
                 loop_angle_rad: float = 0.5, loop_min_gap: int = 30, max_loop_candidates: int = 2,
                 sigma_t_m: float = 0.003, huber_k: float = 3.0, cauchy_k: float = 1.0, final_lm: bool = True,
                 anchor: Optional[str] = None, anchor_options: Optional[dict] = None, anchor_sigma_t_m: float = 0.003,
                 anchor_sigma_r_rad: float = 0.002, keyframe_frontend_options: Optional[dict] = DEFAULT_KEYFRAME_FRONTEND,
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
        self.keyframe_window = max(1, int(keyframe_window))
        self.frame_to_keyframe = bool(frame_to_keyframe)
        self.loop_closure = bool(loop_closure)
        self.loop_radius_m = float(loop_radius_m)
        self.loop_angle_rad = float(loop_angle_rad)
        self.loop_min_gap = int(loop_min_gap)
        self.max_loop_candidates = int(max_loop_candidates)
        self.sigma_t_m = float(sigma_t_m)
        self.huber_k = float(huber_k)
        self.cauchy_k = float(cauchy_k)
        self.final_lm = bool(final_lm)
        if not keyframe_sigma_scale > 0:
            raise ConfigError(f"posegraph: keyframe_sigma_scale must be > 0, got {keyframe_sigma_scale}")
        self.keyframe_sigma_scale = float(keyframe_sigma_scale)
        if anchor not in (None, "", "kiss"):
            raise ConfigError(f"posegraph: anchor must be 'kiss' or None, got {anchor!r}")
        self.anchor = anchor or None
        self.anchor_options = dict({"pixel_stride": 1} if anchor_options is None else anchor_options)
        self.anchor_sigma_t_m = float(anchor_sigma_t_m)
        self.anchor_sigma_r_rad = float(anchor_sigma_r_rad)
        #: edges of the last `track` call: (a, b, kind) with kind in {"seq", "key", "loop", "weak"}
        self.edges: list[tuple[int, int, str]] = []

    # ------------------------------------------------------------ pairwise
    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        """A single pair has no graph: this is the front end's estimate."""
        return self.frontend.estimate(frame_a, frame_b, init_T_b_a)

    # ------------------------------------------------------------ noise
    def _noise(self, rel: RelativePose, robust: str, scale: float = 1.0):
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
        if robust == "huber":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.huber_k), base)
        if robust == "cauchy":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(self.cauchy_k), base)
        return base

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
        kept: dict[int, object] = {}  # prepared frames of keyframes (for keyframe/loop edges)
        good_idx, good_frame = 0, None
        last_idx, last_frame = None, None
        prev_frame = None
        velocity = np.eye(4)
        suspect = None  # measured pose of the last frame the motion check rejected (until a frame is tracked)
        anchor = create(self.anchor, **self.anchor_options).tracker() if self.anchor else None
        anchor_pose: dict[int, np.ndarray] = {}
        anchor_noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(self.huber_k),
            gtsam.noiseModel.Diagonal.Sigmas(np.array([self.anchor_sigma_r_rad] * 3 + [self.anchor_sigma_t_m] * 3)))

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
            if anchor is not None:
                pa, why = anchor.step(cur, block)
                if not why:
                    anchor_pose[i] = pa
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
                    add(new, i, ref, rel.T_b_a, self._noise(rel, "huber", np.sqrt(i - ref)), "seq")
                    if confirm is not None and confirm.valid:  # the confirmed jump: tie the frame before too
                        add(new, i, last_idx, confirm.T_b_a, self._noise(confirm, "huber"), "seq")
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
                is_kf = i - kf >= self.keyframe_every
                targets = keyframes[-self.keyframe_window:] if is_kf else ([kf] if self.frame_to_keyframe else [])
                cur_kf = cur if kfe is fe else None
                for k in targets:
                    if k == i - 1 or k not in kept:
                        continue
                    if cur_kf is None:
                        cur_kf = kfe.prepare(frame, i)
                    rk = kfe.register(cur_kf, kept[k], se3_inv(est[k]) @ T_cur, gap=i - k)
                    if rk.valid:
                        add(new, i, k, rk.T_b_a, self._noise(rk, "huber", self.keyframe_sigma_scale), "key")
                if is_kf and kf in anchor_pose and i in anchor_pose:
                    add(new, i, kf, se3_inv(anchor_pose[kf]) @ anchor_pose[i], anchor_noise, "anchor")
                if is_kf:
                    if cur_kf is None:
                        cur_kf = kfe.prepare(frame, i)
                    if self.loop_closure:
                        self._loops(i, cur_kf, T_cur, keyframes, kept, est, new, add)
                    keyframes.append(i)
                    kept[i] = cur_kf
                    # keyframes that are no longer edge targets: free their pyramids (loop closure
                    # may still register against them: then only the large cached views go)
                    for k in keyframes[:-self.keyframe_window]:
                        if k in kept:
                            if self.loop_closure:
                                kept[k].trim()
                            else:
                                del kept[k]
            values.insert(X(i), gtsam.Pose3(T_cur))
            est.append(T_cur)
            isam.update(new, values)
            res = isam.calculateEstimate()
            if any(k in ("key", "loop", "anchor") for (_, _, k) in self.edges[n_edges:]):
                est = [res.atPose3(X(j)).matrix() for j in range(i + 1)]
            else:
                est[-1] = res.atPose3(X(i)).matrix()
            valid = not reason and not warn
            out.add(est[-1], valid, "; ".join(r for r in (reason, warn) if r), (time.perf_counter() - t0) * 1000)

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
        n_loop = sum(1 for e in self.edges if e[2] == "loop")
        log.info("posegraph: %d frames, %d edges (%d keyframe, %d loop)", n, len(self.edges),
                 sum(1 for e in self.edges if e[2] == "key"), n_loop)
        return out.build()

    def _loops(self, i, cur, T_cur, keyframes, kept, est, new, add) -> None:
        """Register keyframe i against nearby older keyframes; add the consistent ones as Cauchy edges."""
        cands = []
        for k in keyframes:
            if i - k < self.loop_min_gap or k not in kept:
                continue
            dt, dr = pose_difference(est[k], T_cur)
            if dt < self.loop_radius_m and dr < self.loop_angle_rad:
                cands.append((dt + 0.1 * dr, k))
        for _, k in sorted(cands)[: self.max_loop_candidates]:
            init = se3_inv(est[k]) @ T_cur
            fwd = self.kf_frontend.register(cur, kept[k], init, gap=10**6)
            if not fwd.valid:
                continue
            bwd = self.kf_frontend.register(kept[k], cur, se3_inv(fwd.T_b_a), gap=10**6)
            from odometry.base import check_forward_backward

            chk = check_forward_backward(fwd, bwd, 0.02, 0.05)
            if chk.valid:
                add(new, i, k, chk.T_b_a, self._noise(chk, "cauchy"), "loop")
