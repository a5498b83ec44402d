"""`sfm`: the learned SfMLearner pose network as a pose source, for odometry and for the adaptation.

Registered in the `odometry.backends` entry-point group (pyproject.toml), so
`odometry.registry.create("sfm", weights=...)` loads it (and torch) only when asked. Its options are
`adapt.pose.config.SfMConfig`'s fields, the same set for `odometry run --backend sfm -o KEY=VALUE` and
`mvss adapt --pose sfm -o KEY=VALUE` (where `adapt.mvss.sfm` trains this source's network jointly).
"""
from __future__ import annotations

import inspect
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
from adapt.pose.config import DEFAULT_KEYFRAME_STRIDE, DEFAULT_SIZE, PoseLossConfig, SfMConfig, parse_size
from adapt.pose.data import PoseNetFrame, frame_pair_batch, prepare_frame
from adapt.pose.losses import pose_loss
from adapt.pose.network import PoseExpNet, pivot_from_depth, pose_vec_to_mat
from adapt.pose.refine import refine_pose_vectors
from adapt.pose.train import checkpoint_loss_config

log = logging.getLogger(__name__)


def pose_network(config: SfMConfig) -> tuple[PoseExpNet, dict]:
    """The network of `config` and the configuration it was trained with: the `weights` checkpoint, or
    without weights a fresh network of the paper's architecture initialised from `seed` (config {})."""
    if config.weights is not None:
        return load_pose_network(Path(config.weights))
    torch.manual_seed(config.seed)
    return PoseExpNet(n_refs=1, output_exp=True, rotation="euler"), {}


def _options_signature(init):
    """`init` as taking `net` and SfMConfig's fields by keyword, with their defaults, so that
    `odometry.registry` lists and checks the options of `create("sfm", ...)` from the one dataclass."""
    kw = inspect.Parameter.KEYWORD_ONLY
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD),
              inspect.Parameter("net", kw, default=None, annotation=Optional[PoseExpNet])]
    params += [inspect.Parameter(name, kw, default=getattr(SfMConfig, name)) for name in SfMConfig.option_names()]
    init.__signature__ = inspect.Signature(params)
    return init


class SfMPoseSource(PoseSource):
    """Relative poses from PoseExpNet, checked forward-backward.

    Args:
        net: an in-memory PoseExpNet (e.g. the one the adaptation trains jointly), instead of `weights`.
        **options: `SfMConfig` fields (weights, size, keyframe_stride, self_train_steps, ...); an unknown
            one is a ConfigError naming it. Without `net` the source needs `weights` or
            `self_train_steps` > 0 (a fresh network tracks nothing useful untrained).
    """

    name = "sfm"

    @_options_signature
    def __init__(self, net: Optional[PoseExpNet] = None, **options) -> None:
        cfg = SfMConfig.from_options(options)
        if net is not None and cfg.weights is not None:
            raise ConfigError("sfm pose source: give weights=CHECKPOINT or net=PoseExpNet, not both")
        if net is None and cfg.weights is None and cfg.self_train_steps == 0:
            raise ConfigError("sfm pose source: give weights=CHECKPOINT, or self_train_steps > 0 to train a "
                              "fresh network on the sequence first")
        saved: dict = {}
        if net is None:
            net, saved = pose_network(cfg)
        self.config = cfg
        self.net = net
        self.size = cfg.size or parse_size(saved.get("size")) or DEFAULT_SIZE
        # the checkpoint's recommendation (export_pose_weights(track=...)), else the default
        self.keyframe_stride = cfg.keyframe_stride or int((saved.get("track") or {}).get("keyframe_stride",
                                                                                          DEFAULT_KEYFRAME_STRIDE))
        if self.keyframe_stride < 1:
            raise ConfigError(f"sfm pose source: keyframe_stride must be >= 1, got {self.keyframe_stride}")
        self._saved = saved
        #: the frame gap of the pairs a caller will ask `estimate` for (the adaptation's); the self-training
        #: then covers it (frame pairs beyond the training gaps are estimated poorly)
        self.pair_gap: Optional[int] = None
        # L_pose of the self-training and of the adaptation's joint term: the checkpoint's loss (the
        # paper's without one), `photometric` applied; a net without the mask decoder has no explainability
        override = {"photometric": cfg.photometric} if cfg.photometric else {}
        self.loss_config: PoseLossConfig = checkpoint_loss_config(saved.get("loss"), net, **override)
        # each self-training starts from these weights, so its result depends on its sequence alone
        self._given_weights = ({k: v.detach().clone() for k, v in net.state_dict().items()}
                               if cfg.self_train_steps > 0 else None)
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)

    def pair_loss(self, frame_t: RGBDFrame, frame_r: RGBDFrame) -> torch.Tensor:
        """L_pose of the pair (target t, reference r) through the network, differentiable (the
        adaptation's joint term)."""
        b = frame_pair_batch([(frame_t, frame_r)], self.size)
        return pose_loss(self.net, b["target"], b["ref"], b["depth_t"], b["K"], self.loss_config, b["depth_r"]).loss

    # ---------------------------------------------------------------- core
    def predict(self, pairs: Sequence[tuple[PoseNetFrame, PoseNetFrame]]) -> tuple[np.ndarray, np.ndarray]:
        """T_ref_tgt for (target, reference) prepared pairs: ([B x 4 x 4] float64, [B] mean explainability).

        With `refine_steps` > 0 the network's vectors are refined photometrically (adapt.pose.refine).
        """
        vec, pivot, masks = self._network_vectors(pairs)
        if self.config.refine_steps > 0:
            tgt = torch.stack([t.rgb_float() for t, _ in pairs])
            ref = torch.stack([r.rgb_float() for _, r in pairs])
            depth = torch.stack([t.depth for t, _ in pairs])
            K = torch.stack([t.K for t, _ in pairs])
            vec = refine_pose_vectors(vec, tgt, ref, depth, K, self.config.refine_steps, self.config.refine_lr,
                                      self.net.rotation, pivot=pivot)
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
        return check_forward_backward(fwd, bwd, self.config.max_translation_m, self.config.max_rotation_rad)

    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        """T_b_a from the network (target a, reference b: its output T_ref_tgt is T_b_a).

        `init_T_b_a` is ignored (the network needs no initial guess). Invalid when the
        backward estimate (target b, reference a), inverted, disagrees by more than the thresholds.
        """
        a, b = prepare_frame(frame_a, self.size), prepare_frame(frame_b, self.size)
        T, fit = self.predict([(a, b), (b, a)])
        return self._relative(T[0], T[1], fit[0], fit[1])

    def self_train_max_gap(self) -> int:
        """Largest frame gap of the self-training: the option, else the checkpoint's (10 without one) widened
        to `pair_gap`."""
        if self.config.self_train_max_gap:
            return self.config.self_train_max_gap
        return max(int(self._saved.get("max_gap", 10)), self.pair_gap or 1)

    def self_train(self, sequence: RGBDSequence, progress: bool = False) -> float:
        """Train the network `self_train_steps` steps on `sequence` (no poses read), starting from the
        weights the source was given, and keep the result in the same network object (whoever holds its
        parameters sees the trained weights). Returns the seconds it took."""
        from adapt.pose.train import continue_training

        cfg, saved = self.config, self._saved
        t0 = time.perf_counter()
        result = continue_training(self.net, [sequence], self.size, cfg.self_train_steps, self.loss_config,
                                   lr=float(cfg.self_train_lr or saved.get("lr", 2e-4)), seed=cfg.seed,
                                   batch_size=int(saved.get("batch_size", 4)), min_gap=int(saved.get("min_gap", 1)),
                                   max_gap=self.self_train_max_gap(),
                                   weights=self._given_weights, progress=progress, lr_schedule="cosine")
        self.net.load_state_dict(result.net.state_dict())
        seconds = time.perf_counter() - t0
        log.info("sfm: trained %d steps on %s without labels (%.0f s, last loss %.4f)", result.step,
                 sequence.name or "the sequence", seconds, result.history[-1]["loss"] if result.history else float("nan"))
        return seconds

    def track(self, sequence: RGBDSequence, progress: bool = False, self_train: bool = True) -> Trajectory:
        """Chain relative poses into camera-to-world poses (after `self_train` when self_train_steps > 0
        and `self_train`; its time is counted in frame 0's ms, so the mean ms/frame includes it and the
        median does not). `self_train=False`: track with the network as it is now (e.g. after the
        adaptation trained it).

        With keyframe_stride s = 1 every frame is registered to the previous one; with s > 1
        frame j is registered to the keyframe k = s * floor((j - 1) / s) (frames 0, s, 2s, ...
        chain), so n/s errors accumulate instead of n, at gaps up to s that the network was
        trained on. Frames whose estimate fails the forward-backward check keep the forward
        estimate (the best available) but are flagged invalid with the reason.
        """
        n = len(sequence)
        if n == 0:
            raise TrackingError(f"{sequence!r}: empty sequence")
        train_ms = self.self_train(sequence, progress) * 1e3 if self_train and self.config.self_train_steps > 0 else 0.0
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
            js = list(range(j0, min(n, j0 + self.config.batch_size)))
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
