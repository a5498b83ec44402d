"""Unsupervised training of PoseExpNet on RGB-D sequences (no pose labels: L_pose only).

Deterministic for a seed: the network is initialised from `seed`, and the pair
order of epoch e is a permutation drawn from numpy's generator seeded by
(seed, e), so a run resumed from a checkpoint replays the same batches.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDSequence
from adapt.pose.checkpoint import load_checkpoint, save_checkpoint
from adapt.pose.config import LR_SCHEDULES, PoseLossConfig, PoseTrainConfig  # noqa: F401 (re-exported)
from adapt.pose.data import FrameCache
from adapt.pose.losses import pose_loss
from adapt.pose.network import PoseExpNet

log = logging.getLogger(__name__)

#: options that must match between a checkpoint and a resumed run
_RESUME_KEYS = ("size", "batch_size", "lr", "min_gap", "max_gap", "seed", "rotation", "output_exp", "max_frames", "loss",
                "pivot", "symmetric", "lr_schedule")


@dataclass
class PoseTrainResult:
    net: PoseExpNet
    step: int
    history: list[dict]
    seconds: float
    median_step_s: float
    optimizer_state: Optional[dict] = None

    def state(self) -> dict:
        """In-memory state to continue from (train_pose(init=...))."""
        return {"model": self.net.state_dict(), "optimizer": self.optimizer_state, "step": self.step,
                "history": self.history}


def steps_per_epoch(n_pairs: int, batch_size: int) -> int:
    return max(1, n_pairs // batch_size)


def _batch_items(pairs: list, step: int, batch_size: int, seed: int) -> list:
    """The pairs of optimiser step `step` (stateless in the step, so resume replays it)."""
    per_epoch = steps_per_epoch(len(pairs), batch_size)
    epoch, k = divmod(step, per_epoch)
    order = np.random.default_rng([seed, epoch]).permutation(len(pairs))
    idx = order[k * batch_size: (k + 1) * batch_size]
    if len(idx) < batch_size:  # fewer pairs than a batch (one step per epoch): wrap around
        idx = np.resize(order, batch_size)
    return [pairs[i] for i in idx]


def _compatible(saved: dict, cfg: PoseTrainConfig, path) -> None:
    now = cfg.to_dict()
    bad = [k for k in _RESUME_KEYS if k in saved and saved[k] != now[k]]
    if bad:
        detail = ", ".join(f"{k}: checkpoint {saved[k]!r} vs now {now[k]!r}" for k in bad)
        raise ConfigError(f"{path}: cannot resume with different options ({detail})")


def train_pose(
    sequences: Sequence[RGBDSequence],
    cfg: PoseTrainConfig,
    out: Optional[str | Path] = None,
    resume: bool = False,
    progress: bool = False,
    cache: Optional[FrameCache] = None,
    init: Optional[dict] = None,
) -> PoseTrainResult:
    """Train PoseExpNet on `sequences` with L_pose; checkpoints to `out` (atomic) when given.

    Args:
        sequences: RGB-D sequences (depth and K used, poses never).
        cfg: PoseTrainConfig.
        out: checkpoint path (written every `cfg.checkpoint_every` steps and at the end).
        resume: continue from `out` if it exists (options must match, see _RESUME_KEYS).
        progress: tqdm bar.
        cache: prepared frames to reuse (must match sequences, cfg.size and cfg.max_frames).
        init: continue from an in-memory state {"model", "optimizer", "step"} (PoseTrainResult.state()),
            e.g. the previous stage of an online run on a longer prefix; not checked against cfg.
            "optimizer" None: a fresh optimiser from those weights.
    """
    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)
    net = PoseExpNet(n_refs=1, output_exp=cfg.output_exp, rotation=cfg.rotation, pivot=cfg.pivot,
                     symmetric=cfg.symmetric)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, betas=(0.9, 0.999))
    step, history = 0, []
    if init is not None:
        net.load_state_dict(init["model"])
        if init.get("optimizer"):  # None: continue from the weights with a fresh optimiser
            opt.load_state_dict(init["optimizer"])
        step, history = int(init["step"]), list(init.get("history", []))
    elif resume and out is not None and Path(out).exists():
        state = load_checkpoint(out)
        _compatible(state.get("config", {}), cfg, out)
        net.load_state_dict(state["model"])
        if state.get("optimizer"):
            opt.load_state_dict(state["optimizer"])
        step, history = state["step"], list(state.get("history", []))
        log.info("resumed %s at step %d", out, step)
    if cache is None:
        cache = FrameCache(sequences, cfg.size, cfg.max_frames)
    pairs = cache.pairs(cfg.min_gap, cfg.max_gap)
    if not pairs:
        n = [len(f) for f in cache.frames]
        raise DataError(f"no training pairs with gaps {cfg.min_gap}..{cfg.max_gap} in sequences of {n} frames")
    log.info("training on %d pairs from %d sequences, %d steps/epoch", len(pairs), len(cache.frames),
             steps_per_epoch(len(pairs), cfg.batch_size))
    net.train()
    times, window = [], []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, unit="step", dynamic_ncols=True)
    while step < cfg.steps:
        t0 = time.perf_counter()
        b = cache.batch(_batch_items(pairs, step, cfg.batch_size, cfg.seed))
        for group in opt.param_groups:
            group["lr"] = cfg.lr_at(step)
        outp = pose_loss(net, b["target"], b["ref"], b["depth_t"], b["K"], cfg.loss, b["depth_r"])
        opt.zero_grad(set_to_none=True)
        outp.loss.backward()
        opt.step()
        step += 1
        times.append(time.perf_counter() - t0)
        window.append({"loss": float(outp.loss.detach()), **outp.stats})
        if step % 50 == 0 or step == cfg.steps:
            history.append({"step": step, **{k: float(np.mean([w[k] for w in window])) for k in window[0]}})
            window = []
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{window[-1]['loss']:.4f}" if window else f"{history[-1]['loss']:.4f}")
        periodic = cfg.checkpoint_every > 0 and step % cfg.checkpoint_every == 0
        if out is not None and (periodic or step == cfg.steps):
            save_checkpoint(out, net, opt, step, cfg.to_dict(), history)
    if bar is not None:
        bar.close()
    net.eval()
    return PoseTrainResult(net=net, step=step, history=history, seconds=time.perf_counter() - t_start,
                       median_step_s=float(np.median(times)) if times else float("nan"),
                       optimizer_state=opt.state_dict())


def checkpoint_loss_config(saved_loss: Optional[dict], net: PoseExpNet, **override) -> PoseLossConfig:
    """A checkpoint's loss options (PoseLossConfig defaults where absent) with `override` applied; a
    network without the mask decoder (e.g. exported weights) trains without explainability weighting."""
    loss = {**(saved_loss or {}), **override}
    if not net.output_exp:
        loss["use_exp"] = False
    return PoseLossConfig(**loss)


def continue_training(net: PoseExpNet, sequences: Sequence[RGBDSequence], size: tuple[int, int], steps: int,
                      loss: PoseLossConfig, lr: float = 2e-4, seed: int = 0, batch_size: int = 4, min_gap: int = 1,
                      max_gap: int = 10, weights: Optional[dict] = None, progress: bool = False,
                      lr_schedule: str = "constant") -> PoseTrainResult:
    """Train `net`'s architecture `steps` steps from its weights (or `weights`, a state dict) with a
    fresh optimiser and no checkpoint file: the pretraining of `mvss adapt --pose sfm` and the
    self-training of the `sfm` pose source."""
    cfg = PoseTrainConfig(size=tuple(size), steps=steps, batch_size=batch_size, lr=lr, lr_schedule=lr_schedule,
                      min_gap=min_gap, max_gap=max_gap,
                      seed=seed, rotation=net.rotation, pivot=net.pivot, symmetric=net.symmetric,
                      output_exp=net.output_exp, loss=loss, checkpoint_every=0)
    init = {"model": weights if weights is not None else net.state_dict(), "optimizer": None, "step": 0}
    return train_pose(list(sequences), cfg, progress=progress, init=init)
