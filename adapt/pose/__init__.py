"""Learned pose source: the SfMLearner PoseExpNet trained by view synthesis through sensor depth.

Public API (imported lazily, so `adapt.pose.baselines` stays torch-free):
    PoseExpNet, pose_vec_to_mat                 (network)
    PoseLossConfig, PoseLossOutput, pose_loss, photometric_loss, explainability_loss   (losses)
    prepare_frame, pair_batch, frame_pair_batch (data)
    PoseTrainConfig, train_pose, continue_training, checkpoint_loss_config   (train)
    SfMConfig                                   (the options of the `sfm` pose source, torch-free)
    save_checkpoint, load_checkpoint, load_pose_network, export_pose_weights (checkpoint)
    SfMPoseSource, refine_pose_vectors          (source, test-time refinement)
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "PoseExpNet": "network", "pose_vec_to_mat": "network",
    "PoseLossConfig": "config", "PoseLossOutput": "losses", "pose_loss": "losses",
    "photometric_loss": "losses", "explainability_loss": "losses",
    "prepare_frame": "data", "pair_batch": "data", "frame_pair_batch": "data", "PoseNetFrame": "data",
    "PoseTrainConfig": "config", "SfMConfig": "config", "train_pose": "train", "continue_training": "train",
    "checkpoint_loss_config": "train",
    "save_checkpoint": "checkpoint", "load_checkpoint": "checkpoint", "load_pose_network": "checkpoint",
    "export_pose_weights": "checkpoint",
    "SfMPoseSource": "source", "refine_pose_vectors": "refine",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"adapt.pose.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'adapt.pose' has no attribute {name!r}")
