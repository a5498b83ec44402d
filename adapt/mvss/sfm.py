"""`--pose sfm`: the `sfm` pose source (adapt.pose.source) with its network trained jointly with the segmenter.

As the paper (section IV-C): the pose network can first be trained alone on the observed sequence
(`self_train_steps`, unsupervised L_pose; or start from a `weights` checkpoint of `mvss train-pose`), then
each MVSS step adds lambda_pose * L_pose of the pair (target t, reference r, target depth) to the total loss,
and the pair's T_t_r comes from the network being trained, checked forward-backward
(`SfMPoseSource.estimate`: the pair is skipped when the two directions disagree by more than the thresholds).
The options are the pose source's (`adapt.pose.config.SfMConfig`), the same as `odometry run --backend sfm`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from adapt.mvss.pose_provider import PairPose, PairPoses
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame, RGBDSequence


class SfMPairPoses(PairPoses):
    """Provider for `--pose sfm`: each pair asks the `sfm` pose source; its network's parameters and L_pose
    join the adaptation. `options`: SfMConfig fields (AdaptConfig.pose_options)."""

    name = "sfm"

    def __init__(self, check: str = "trajectory", options: Optional[dict] = None) -> None:
        super().__init__()
        from adapt.pose.config import DEFAULT_KEYFRAME_STRIDE, SfMConfig
        from adapt.pose.source import SfMPoseSource, pose_network

        options = dict(options or {})
        config = SfMConfig.from_options(options)
        # without weights the joint training starts from a fresh network (the source alone would refuse it)
        net = None if config.weights else pose_network(config)[0]
        self.source = SfMPoseSource(net=net, **options)
        if config.keyframe_stride is None:  # a checkpoint's recommendation is for it as trained, not as adapted
            self.source.keyframe_stride = DEFAULT_KEYFRAME_STRIDE
        self.source.net.train()
        self._self_trained = False

    @property
    def pair_gap(self) -> Optional[int]:
        """The adaptation's frame gap (set by the trainer): the self-training covers it."""
        return self.source.pair_gap

    @pair_gap.setter
    def pair_gap(self, gap: Optional[int]) -> None:
        self.source.pair_gap = gap

    @property
    def net(self):
        """The pose network the adaptation trains (the source's)."""
        return self.source.net

    def prepare(self, seq_index: int, sequence: RGBDSequence, cache_dir: Optional[Path] = None) -> None:
        """Before the first sequence: the source's self-training on it (`self_train_steps`; none by default)."""
        if self.source.config.self_train_steps and not self._self_trained:
            self.source.self_train(sequence)
            self.source.net.train()
        self._self_trained = True

    def pair(self, seq_index, sequence, r, t, frame_r: RGBDFrame, frame_t: RGBDFrame) -> PairPose:
        rel = self.source.estimate(frame_r, frame_t)  # T_b_a with a = r, b = t: T_t_r
        ok = bool(rel.valid and np.all(np.isfinite(rel.T_b_a)))
        return PairPose(rel.T_b_a, ok, rel.reason)

    def parameters(self) -> list:
        return list(self.source.net.parameters())

    def pose_loss(self, frame_r: RGBDFrame, frame_t: RGBDFrame):
        return self.source.pair_loss(frame_t, frame_r)

    def state_dict(self) -> dict:
        return {"net": self.source.net.state_dict(), "pretrained": self._self_trained}

    def load_state_dict(self, state: dict) -> None:
        if state.get("net"):
            self.source.net.load_state_dict(state["net"])
            self._self_trained = bool(state.get("pretrained", True))


def track_all(result, sequences) -> dict:
    """Trajectories of `sequences` tracked with the (jointly trained) pose network of an adaptation result."""
    provider = getattr(result, "poses", None)
    if not isinstance(provider, SfMPairPoses):
        raise ConfigError("track_all: the adaptation result has no sfm pose provider")
    return {i: provider.source.track(s, self_train=False) for i, s in enumerate(sequences)}
