"""ATE of the learned pose source as the number of training frames grows (the paper's Fig. 4).

Two modes, both without labels (ground truth only scores the result):
- "fresh": for each prefix length n a new network (same seed, same number of
  steps) is trained on frames [0, n): the effect of the data alone.
- "online": one network, as in MVSS where the video is observed once: it trains
  `steps` steps on frames [0, n_1), then continues `steps` more on [0, n_2), ...
  (frames seen and steps grow together).
The trajectory each network gives for the evaluation frames is scored by
SE(3)-aligned ATE; the identity and constant-velocity baselines on the same frames.
"""
from __future__ import annotations

import copy
import logging
import time
from typing import Optional, Sequence

import numpy as np

from mvss_geo.datasets import SubsetSequence
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDSequence
from mvss_geo.metrics import ate_rmse
from adapt.pose.baselines import ConstantVelocityPoseSource, IdentityPoseSource
from adapt.pose.data import FrameCache
from adapt.pose.source import SfMPoseSource
from adapt.pose.train import PoseTrainConfig, train_pose

log = logging.getLogger(__name__)


def sequence_ate(sequence: RGBDSequence, T_world_cam: np.ndarray) -> float:
    """`mvss_geo.metrics.ate_rmse` of poses of `sequence`; a ConfigError when it has no ground truth."""
    value = ate_rmse(sequence.gt_poses, T_world_cam)
    if value is None:
        raise ConfigError(f"{sequence.name or sequence.path}: no ground-truth poses to compute ATE against")
    return value


def pose_curve(
    sequence: RGBDSequence,
    prefixes: Sequence[int],
    cfg: PoseTrainConfig,
    eval_indices: Optional[Sequence[int]] = None,
    progress: bool = False,
    mode: str = "fresh",
    keyframe_stride: int = 8,
    train_sequences: Optional[Sequence[RGBDSequence]] = None,
    save_last=None,
) -> dict:
    """Train on growing prefixes and score each network by ATE.

    Args:
        sequence: an RGB-D sequence with ground truth (used only for scoring).
        prefixes: numbers of training frames, increasing; each <= len(sequence).
        cfg: training options (cfg.max_frames is replaced by the prefix).
        eval_indices: frames whose trajectory is scored (default: the whole sequence).
        mode: "fresh" (independent runs of cfg.steps) or "online" (one run, cfg.steps more per prefix).
        keyframe_stride: of the SfMPoseSource that tracks the evaluation frames.
        train_sequences: train on these instead (held-out scoring of `sequence`): prefix n takes the
            first n // k frames of each of the k sequences (the rest of n to the first ones).
        save_last: write the network of the last (largest) prefix there (`mvss train-pose` checkpoint).
    Returns:
        {"points": [{"frames", "ate_m", "invalid_frames", "train_s", "final_loss"}], "identity_ate_m",
         "constvel_ate_m", "eval_frames", "config"}
    """
    prefixes = sorted(int(p) for p in prefixes)
    train = list(train_sequences) if train_sequences else [sequence]
    k_seq = len(train)
    total = sum(len(s) for s in train)
    if not prefixes or prefixes[0] < k_seq * (cfg.min_gap + 1) or prefixes[-1] > total:
        raise ConfigError(f"prefixes must lie in [{k_seq * (cfg.min_gap + 1)}, {total}], got {prefixes}")

    def split(n: int) -> list[int]:
        """Frames taken from each training sequence for a prefix of n frames in all."""
        return [n // k_seq + (1 if i < n % k_seq else 0) for i in range(k_seq)]

    if any(c > len(s) for c, s in zip(split(prefixes[-1]), train)):
        raise ConfigError(f"prefix {prefixes[-1]} needs more frames than some training sequence has")
    ev = SubsetSequence(sequence, eval_indices) if eval_indices is not None else sequence
    full = FrameCache(train, cfg.size, max(split(prefixes[-1])))
    out = {"eval_frames": len(ev), "config": cfg.to_dict(), "points": [],
           "identity_ate_m": sequence_ate(ev, IdentityPoseSource().track(ev).T_world_cam),
           "constvel_ate_m": sequence_ate(ev, ConstantVelocityPoseSource().track(ev).T_world_cam)}
    if mode not in ("fresh", "online"):
        raise ConfigError(f"pose-curve mode must be 'fresh' or 'online', got {mode!r}")
    out["mode"] = mode
    out["keyframe_stride"] = keyframe_stride
    state = None
    for k, n in enumerate(prefixes):
        c = copy.deepcopy(cfg)
        c.max_frames = max(split(n))
        if mode == "online":
            c.steps = cfg.steps * (k + 1)
        cache = copy.copy(full)
        cache.frames = [f[:m] for f, m in zip(full.frames, split(n))]
        t0 = time.perf_counter()
        res = train_pose(train, c, cache=cache, progress=progress, init=state)
        if mode == "online":
            state = res.state()
        train_s = time.perf_counter() - t0
        traj = SfMPoseSource(net=res.net, size=cfg.size, keyframe_stride=keyframe_stride).track(ev)
        point = {"frames": n, "steps": res.step, "ate_m": sequence_ate(ev, traj.T_world_cam),
                 "invalid_frames": int((~traj.valid).sum()), "train_s": train_s,
                 "final_loss": res.history[-1]["loss"] if res.history else float("nan")}
        log.info("prefix %d: ATE %.4f m (%d frames flagged), %.0f s", n, point["ate_m"], point["invalid_frames"], train_s)
        out["points"].append(point)
    if save_last is not None:
        from adapt.pose.checkpoint import save_checkpoint

        save_checkpoint(save_last, res.net, None, res.step, c.to_dict(), res.history)
        out["saved"] = str(save_last)
    return out


def plot_curve(result: dict, path, title: str = "") -> None:
    """ATE against training frames, with the baselines as horizontal lines (PNG, written atomically)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mvss_geo.io_utils import atomic_write_bytes

    xs = [p["frames"] for p in result["points"]]
    ys = [p["ate_m"] * 100 for p in result["points"]]
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    ax.plot(xs, ys, "o-", label="sfm (PoseExpNet)")
    ax.axhline(result["identity_ate_m"] * 100, color="gray", ls="--", label="identity")
    ax.axhline(result["constvel_ate_m"] * 100, color="tab:red", ls=":", label="constant velocity (GT 0->1)")
    ax.set_xlabel("training frames seen")
    ax.set_ylabel("ATE RMSE (cm, SE(3)-aligned)")
    ax.set_xscale("log")
    ax.set_xticks(xs)
    ax.set_xticklabels([str(x) for x in xs])
    ax.minorticks_off()
    ax.set_title(title or f"{result['eval_frames']} evaluation frames")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
