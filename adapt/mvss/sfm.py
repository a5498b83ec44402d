"""`--pose sfm`: the SfMLearner pose network (adapt.pose) trained jointly with the segmenter.

As the paper (section IV-C): the pose network can first be trained alone on the
observed sequences (`pretrain_steps`, unsupervised L_pose; or start from a
`weights` checkpoint of `mvss train-pose`), then each MVSS step adds
lambda_pose * L_pose of the pair (target t, reference r, target depth) to the
total loss, and the pair's T_t_r comes from the network being trained, checked
forward-backward (`SfMPoseSource.estimate`: the pair is skipped when the two
directions disagree by more than 0.05 m / 0.1 rad).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from adapt.mvss.pose_provider import PairPose, PairPoses
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame, RGBDSequence

log = logging.getLogger(__name__)


class SfMPairPoses(PairPoses):
    """Provider for `--pose sfm`. Options (`pose_options`): weights, size, pretrain_steps, pretrain_lr,
    max_translation_m, max_rotation_rad, photometric ("l1" | "ssim")."""

    name = "sfm"

    def __init__(self, check: str = "trajectory", options: Optional[dict] = None) -> None:
        super().__init__()
        from adapt.pose import PoseExpNet, SfMPoseSource, load_pose_network
        from adapt.pose.train import checkpoint_loss_config

        opts = dict(options or {})
        known = {"weights", "size", "pretrain_steps", "pretrain_lr", "max_translation_m", "max_rotation_rad",
                 "photometric", "seed"}
        unknown = sorted(set(opts) - known)
        if unknown:
            raise ConfigError(f"sfm pose options: unknown {unknown}; known: {sorted(known)}")
        self.pretrain_steps = int(opts.get("pretrain_steps", 0))
        self.pretrain_lr = float(opts.get("pretrain_lr", 2e-4))
        self.seed = int(opts.get("seed", 0))
        # A checkpoint of `mvss train-pose` / `mvss export-pose` brings its own input size, loss and
        # architecture (pivot, symmetric output, with or without the mask decoder); the joint L_pose and
        # any pretraining use them, so an exported (decoder-less) net trains with the plain photometric loss.
        ckpt_config: dict = {}
        if opts.get("weights"):
            self.net, ckpt_config = load_pose_network(Path(opts["weights"]))
        else:
            torch.manual_seed(self.seed)
            self.net = PoseExpNet(n_refs=1, output_exp=True, rotation="euler")
        self.net.train()
        size = opts.get("size") or ckpt_config.get("size")
        self.source = SfMPoseSource(net=self.net, size=size,
                                    max_translation_m=opts.get("max_translation_m", 0.05),
                                    max_rotation_rad=opts.get("max_rotation_rad", 0.1))
        override = {"photometric": opts["photometric"]} if "photometric" in opts else {}
        self.loss_cfg = checkpoint_loss_config(ckpt_config.get("loss"), self.net, **override)
        self._pretrained = False

    def prepare(self, seq_index: int, sequence: RGBDSequence, cache_dir: Optional[Path] = None) -> None:
        """Before the first sequence: optional pose-only pretraining (unsupervised) on that sequence."""
        if self.pretrain_steps and not self._pretrained:
            from adapt.pose.train import continue_training

            # continue from the current weights (a `weights` checkpoint), fresh optimiser
            res = continue_training(self.net, [sequence], self.source.size, self.pretrain_steps, self.loss_cfg,
                                    lr=self.pretrain_lr, seed=self.seed)
            self.net.load_state_dict(res.net.state_dict())
            self.net.train()
        self._pretrained = True

    def pair(self, seq_index, sequence, r, t, frame_r: RGBDFrame, frame_t: RGBDFrame) -> PairPose:
        rel = self.source.estimate(frame_r, frame_t)  # T_b_a with a = r, b = t: T_t_r
        self.net.train()
        ok = bool(rel.valid and np.all(np.isfinite(rel.T_b_a)))
        return PairPose(rel.T_b_a, ok, rel.reason)

    def parameters(self) -> list:
        return list(self.net.parameters())

    def pose_loss(self, frame_r: RGBDFrame, frame_t: RGBDFrame):
        from adapt.pose import frame_pair_batch, pose_loss

        b = frame_pair_batch([(frame_t, frame_r)], self.source.size)
        return pose_loss(self.net, b["target"], b["ref"], b["depth_t"], b["K"], self.loss_cfg, b["depth_r"]).loss

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "pretrained": self._pretrained}

    def load_state_dict(self, state: dict) -> None:
        if state.get("net"):
            self.net.load_state_dict(state["net"])
            self._pretrained = bool(state.get("pretrained", True))


def track_all(result, sequences) -> dict:
    """Trajectories of `sequences` tracked with the (jointly trained) pose network of an adaptation result."""
    provider = getattr(result, "poses", None)
    if not isinstance(provider, SfMPairPoses):
        raise ConfigError("track_all: the adaptation result has no sfm pose provider")
    return {i: provider.source.track(s) for i, s in enumerate(sequences)}
