"""`sfm`: the learned SfMLearner pose network as an odometry pose source.

Registered in the `odometry.backends` entry-point group (pyproject.toml), so
`odometry.registry.create("sfm", weights=...)` loads it (and torch) only when asked.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from mvss_geo.errors import ConfigError, TrackingError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import se3_inv
from odometry.base import PoseSource, RelativePose, Trajectory, check_forward_backward
from adapt.pose.checkpoint import load_pose_network
from adapt.pose.data import DEFAULT_SIZE, PoseNetFrame, prepare_frame
from adapt.pose.network import PoseExpNet, pivot_from_depth, pose_vec_to_mat
from adapt.pose.refine import refine_pose_vectors

log = logging.getLogger(__name__)


def _size_option(value, name: str) -> Optional[tuple[int, int]]:
    """A (width, height) option given as a pair or as "WxH" / "W,H" text; None when not given."""
    if not value:
        return None
    try:
        parts = value.lower().replace("x", ",").split(",") if isinstance(value, str) else value
        size = tuple(int(v) for v in parts)
    except (TypeError, ValueError):
        size = ()
    if len(size) != 2:
        raise ConfigError(f"sfm pose source: {name} must be (width, height) or 'WxH', got {value!r}")
    return size


class SfMPoseSource(PoseSource):
    """Relative poses from PoseExpNet, checked forward-backward.

    Args:
        weights: checkpoint of `mvss train-pose` (or give `net`).
        net: an in-memory PoseExpNet (e.g. the one the adaptation trains online).
        size: (width, height) the network runs at; default: the checkpoint's training size, else 320x240.
        max_translation_m, max_rotation_rad: forward-backward thresholds (paper / MVSS code: 0.05 m, 0.1 rad).
        batch_size: pairs per network call in `track`.
        threads: torch CPU threads (None: leave torch's setting).
        refine_steps: test-time photometric refinement iterations per pair (0: the network alone).
        refine_lr: Adam step of that refinement (metres / radians).
        keyframe_stride: in `track`, register each frame to the last keyframe (every s-th frame)
            instead of the previous frame (see `track`). Default: the checkpoint's
            config["track"]["keyframe_stride"] (set by `export_pose_weights`), else 8 (on 7-Scenes frames
            0-299 a net of 800 steps gave ATE 15.6 cm with 8 against 45.4 cm with 1, docs/sfm.md).
        self_train_steps: before `track`, train the network this many steps on the sequence it is
            about to track, without labels (L_pose with the checkpoint's loss, gaps and learning rate;
            the online use of MVSS); 0: track with the weights as given. Each `track` call starts again
            from the given weights; `estimate` does not train (it uses the network of the last `track`);
            the weights file is not changed.
        self_train_max_gap: largest frame gap of those training pairs (default: the checkpoint's).
            The self-training uses the checkpoint's loss, with its learning rate decayed to 0 over the
            steps (cosine), so the network that tracks is a settled point of the training rather than one
            noisy Adam iterate (docs/sfm.md, "Defaults and why").
        seed: pair order of the self-training (deterministic for a seed).
    """

    name = "sfm"

    def __init__(self, weights: Optional[str] = None, net: Optional[PoseExpNet] = None,
                 size: Optional[Sequence[int]] = None, max_translation_m: float = 0.05,
                 max_rotation_rad: float = 0.1, batch_size: int = 16, threads: Optional[int] = None,
                 refine_steps: int = 0, refine_lr: float = 2e-3, keyframe_stride: Optional[int] = None,
                 self_train_steps: int = 0, self_train_max_gap: Optional[int] = None, seed: int = 0) -> None:
        if (weights is None) == (net is None):
            raise ConfigError("sfm pose source: give exactly one of weights=CHECKPOINT or net=PoseExpNet")
        config: dict = {}
        if weights is not None:
            net, config = load_pose_network(Path(weights))
        self.size = _size_option(size, "size") or _size_option(config.get("size") or DEFAULT_SIZE, "size")
        self.net = net
        self.max_translation_m = float(max_translation_m)
        self.max_rotation_rad = float(max_rotation_rad)
        self.batch_size = int(batch_size)
        self.refine_steps = int(refine_steps)
        self.refine_lr = float(refine_lr)
        if keyframe_stride is None:  # the checkpoint's recommendation (export_pose_weights(track=...)), else 8
            keyframe_stride = (config.get("track") or {}).get("keyframe_stride", 8)
        if int(keyframe_stride) < 1:
            raise ConfigError(f"sfm pose source: keyframe_stride must be >= 1, got {keyframe_stride}")
        self.keyframe_stride = int(keyframe_stride)
        if int(self_train_steps) < 0:
            raise ConfigError(f"sfm pose source: self_train_steps must be >= 0, got {self_train_steps}")
        self.self_train_steps = int(self_train_steps)
        self.self_train_max_gap = self_train_max_gap
        self.seed = int(seed)
        self._train_config = config
        # each track() self-trains from these weights, so its result depends on its sequence alone
        self._given_weights = ({k: v.detach().clone() for k, v in net.state_dict().items()}
                               if self.self_train_steps > 0 else None)
        if threads is not None:
            torch.set_num_threads(int(threads))

    # ---------------------------------------------------------------- core
    def predict(self, pairs: Sequence[tuple[PoseNetFrame, PoseNetFrame]]) -> tuple[np.ndarray, np.ndarray]:
        """T_ref_tgt for (target, reference) prepared pairs: ([B x 4 x 4] float64, [B] mean explainability).

        With `refine_steps` > 0 the network's vectors are refined photometrically (adapt.pose.refine).
        """
        vec, pivot, masks = self._network_vectors(pairs)
        if self.refine_steps > 0:
            tgt = torch.stack([t.rgb_float() for t, _ in pairs])
            ref = torch.stack([r.rgb_float() for _, r in pairs])
            depth = torch.stack([t.depth for t, _ in pairs])
            K = torch.stack([t.K for t, _ in pairs])
            vec = refine_pose_vectors(vec, tgt, ref, depth, K, self.refine_steps, self.refine_lr, self.net.rotation,
                                      pivot=pivot)
        T = pose_vec_to_mat(vec, self.net.rotation, pivot).double().numpy()
        fit = masks[0].mean(dim=(1, 2, 3)).double().numpy() if masks else np.full(len(pairs), np.nan)
        return T, fit

    def _keyframe_of(self, j: int) -> int:
        """The frame `track` registers frame j (>= 1) to: the last keyframe (every keyframe_stride-th) before it."""
        return self.keyframe_stride * ((j - 1) // self.keyframe_stride)

    def _network_vectors(self, pairs: Sequence[tuple[PoseNetFrame, PoseNetFrame]]
                         ) -> tuple[torch.Tensor, Optional[torch.Tensor], list]:
        """The network's [B x 6] pose vectors (T_ref_tgt), their pivots (None without the pivot
        parameterisation) and the explainability masks, for (target, reference) pairs."""
        was_training = self.net.training
        self.net.eval()
        tgt = torch.stack([t.rgb_float() for t, _ in pairs])
        ref = torch.stack([r.rgb_float() for _, r in pairs])
        with torch.no_grad():
            pose, masks = self.net(tgt * 2 - 1, ref * 2 - 1)
        self.net.train(was_training)
        depth = torch.stack([t.depth for t, _ in pairs])
        pivot = pivot_from_depth(depth) if getattr(self.net, "pivot", "none") == "depth" else None
        return pose[:, 0], pivot, masks

    def _relative(self, T_fwd: np.ndarray, T_bwd: np.ndarray, fit_f: float, fit_b: float) -> RelativePose:
        fwd = RelativePose(T_fwd, True, float(fit_f))
        bwd = RelativePose(T_bwd, True, float(fit_b))
        return check_forward_backward(fwd, bwd, self.max_translation_m, self.max_rotation_rad)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        """T_b_a from the network (target a, reference b: its output T_ref_tgt is T_b_a).

        `init_T_b_a` is ignored (the network needs no initial guess). Invalid when the
        backward estimate (target b, reference a), inverted, disagrees by more than the thresholds.
        """
        a, b = prepare_frame(frame_a, self.size), prepare_frame(frame_b, self.size)
        T, fit = self.predict([(a, b), (b, a)])
        return self._relative(T[0], T[1], fit[0], fit[1])

    def self_train(self, sequence: RGBDSequence, progress: bool = False) -> float:
        """Train the network `self_train_steps` steps on `sequence` (no poses read), starting from the
        weights the source was given, and use the result from now on. Returns the seconds it took."""
        from adapt.pose.train import checkpoint_loss_config, continue_training

        saved = self._train_config
        t0 = time.perf_counter()
        result = continue_training(self.net, [sequence], self.size, self.self_train_steps,
                                   checkpoint_loss_config(saved.get("loss"), self.net),
                                   lr=float(saved.get("lr", 2e-4)), seed=self.seed,
                                   batch_size=int(saved.get("batch_size", 4)), min_gap=int(saved.get("min_gap", 1)),
                                   max_gap=int(self.self_train_max_gap or saved.get("max_gap", 10)),
                                   weights=self._given_weights, progress=progress,
                                   lr_schedule="cosine")
        self.net = result.net
        seconds = time.perf_counter() - t0
        log.info("sfm: trained %d steps on %s without labels (%.0f s, last loss %.4f)", result.step,
                 sequence.name or "the sequence", seconds, result.history[-1]["loss"] if result.history else float("nan"))
        return seconds

    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        """Chain relative poses into camera-to-world poses (after `self_train` when self_train_steps > 0;
        its time is counted in frame 0's ms, so the mean ms/frame includes it and the median does not).

        With keyframe_stride s = 1 every frame is registered to the previous one; with s > 1
        frame j is registered to the keyframe k = s * floor((j - 1) / s) (frames 0, s, 2s, ...
        chain), so n/s errors accumulate instead of n, at gaps up to s that the network was
        trained on. Frames whose estimate fails the forward-backward check keep the forward
        estimate (the best available) but are flagged invalid with the reason.
        """
        n = len(sequence)
        if n == 0:
            raise TrackingError(f"{sequence!r}: empty sequence")
        train_ms = self.self_train(sequence, progress) * 1e3 if self.self_train_steps > 0 else 0.0
        gt = sequence.gt_poses
        T0 = gt[0] if gt is not None and np.all(np.isfinite(gt[0])) else np.eye(4)
        poses = np.zeros((n, 4, 4))
        poses[0] = T0
        valid = np.ones(n, dtype=bool)
        reasons = [""] * n
        ms = np.zeros(n)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, unit="frame", dynamic_ncols=True, desc="sfm")
            bar.update(1)
        t0 = time.perf_counter()
        prepared = {0: prepare_frame(sequence[0], self.size)}
        ms[0] = (time.perf_counter() - t0) * 1e3 + train_ms  # the self-training delays the first pose
        j0 = 1
        while j0 < n:
            t0 = time.perf_counter()
            js = list(range(j0, min(n, j0 + self.batch_size)))
            kfs = [self._keyframe_of(j) for j in js]
            for j in js:
                prepared[j] = prepare_frame(sequence[j], self.size)
            # forward: target keyframe, reference j -> T_j_kf; backward: target j, reference keyframe
            fwd = [(prepared[k], prepared[j]) for k, j in zip(kfs, js)]
            T, fit = self.predict(fwd + [(b, a) for a, b in fwd])
            m = len(js)
            per_frame = (time.perf_counter() - t0) * 1e3 / m
            for i, (k, j) in enumerate(zip(kfs, js)):
                rel = self._relative(T[i], T[m + i], fit[i], fit[m + i])
                poses[j] = poses[k] @ se3_inv(rel.T_b_a)
                valid[j] = rel.valid
                reasons[j] = rel.reason
                ms[j] = per_frame
            keep = self._keyframe_of(js[-1] + 1)  # the keyframe the next frame needs
            prepared = {i: f for i, f in prepared.items() if i == keep}
            if bar is not None:
                bar.update(m)
            j0 += m
        if bar is not None:
            bar.close()
        n_bad = int((~valid).sum())
        if n_bad:
            log.info("sfm: %d of %d frames failed the forward-backward check", n_bad, n)
        return Trajectory(T_world_cam=poses, timestamps=np.asarray(sequence.timestamps, dtype=np.float64),
                          valid=valid, reasons=reasons, frame_names=list(sequence.frame_names), ms_per_frame=ms)
