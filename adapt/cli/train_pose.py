"""`mvss train-pose`: unsupervised pretraining of the SfMLearner pose network (L_pose, no pose labels)."""
from __future__ import annotations

import argparse

from mvss_geo.command_line import DEPTH_AS_STORED_HELP, INTRINSICS_HELP, positive_int

OUTPUTS = {"out": "file"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from adapt.pose.config import LR_SCHEDULES, PoseLossConfig, PoseTrainConfig

    cfg, loss = PoseTrainConfig(), PoseLossConfig()
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE",
                   help="RGB-D sequence folders (any layout open_sequence reads) or synth:SEED[:FRAMES]")
    p.add_argument("--out", required=True, help="checkpoint to write (atomically, also during training)")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--steps", type=int, default=None, help=f"optimiser steps in total (default {cfg.steps})")
    g.add_argument("--epochs", type=float, default=None, help="passes over all training pairs instead of --steps")
    p.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    p.add_argument("--size", default="{}x{}".format(*cfg.size), help="network input WIDTHxHEIGHT")
    p.add_argument("--batch-size", type=int, default=cfg.batch_size)
    p.add_argument("--lr", type=float, default=cfg.lr)
    p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=cfg.lr_schedule,
                   help="constant: SfMLearner's; cosine: decayed to 0 at the last step")
    p.add_argument("--min-gap", type=int, default=cfg.min_gap)
    p.add_argument("--max-gap", type=int, default=cfg.max_gap, help="largest frame gap of a training pair")
    p.add_argument("--max-frames", type=positive_int, default=None, help="use only the first N frames of each sequence")
    p.add_argument("--photometric", choices=("l1", "ssim"), default=loss.photometric, help="l1: the paper; ssim: 0.85 SSIM + 0.15 L1")
    p.add_argument("--auto-mask", action="store_true", help="Monodepth2 auto-masking of static pixels")
    p.add_argument("--no-exp", action="store_true", help="no explainability mask (plain photometric loss)")
    p.add_argument("--lambda-e", type=float, default=loss.lambda_e)
    p.add_argument("--depth-weight", type=float, default=loss.depth_weight,
                   help="weight of the geometric depth-consistency term (SC-SfMLearner; 0: the paper's loss)")
    p.add_argument("--rotation", choices=("euler", "axisangle"), default=cfg.rotation)
    add_pose_model_arguments(p)
    p.add_argument("--seed", type=int, default=cfg.seed)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--checkpoint-every", type=int, default=cfg.checkpoint_every)
    p.add_argument("--no-progress", action="store_true")


def add_pose_model_arguments(p: argparse.ArgumentParser) -> None:
    """Pose-network options shared by train-pose and pose-curve (adapt.pose.network; paper: off / none)."""
    from adapt.pose.config import PoseTrainConfig

    p.add_argument("--symmetric", action="store_true",
                   help="antisymmetric pose output (swapping the images negates it): no input-independent collapse")
    p.add_argument("--pivot", choices=("none", "depth"), default=PoseTrainConfig.pivot,
                   help="depth: rotation about the target's median-depth point (an orbit becomes a pure rotation)")


def parse_size(text: str) -> tuple[int, int]:
    from mvss_geo.errors import ConfigError

    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as exc:
        raise ConfigError(f"--size must be WIDTHxHEIGHT, got {text!r}") from exc
    return w, h


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.pose.data import FrameCache
    from adapt.pose.losses import PoseLossConfig
    from adapt.pose.sequences import open_pose_sequences
    from adapt.pose.train import PoseTrainConfig, steps_per_epoch, train_pose

    if args.threads:
        torch.set_num_threads(args.threads)
    from mvss_geo.command_line import reader_options

    seqs = open_pose_sequences(args.sequences, args.max_frames, **reader_options(args.intrinsics, args.depth_as_stored))
    loss = PoseLossConfig(photometric=args.photometric, lambda_e=args.lambda_e, use_exp=not args.no_exp,
                          auto_mask=args.auto_mask, depth_weight=args.depth_weight)
    cfg = PoseTrainConfig(size=parse_size(args.size), batch_size=args.batch_size, lr=args.lr,
                      lr_schedule=args.lr_schedule, min_gap=args.min_gap,
                      max_gap=args.max_gap, seed=args.seed, rotation=args.rotation, output_exp=not args.no_exp,
                      loss=loss, checkpoint_every=args.checkpoint_every, max_frames=args.max_frames,
                      pivot=args.pivot, symmetric=args.symmetric)
    cache = FrameCache(seqs, cfg.size, cfg.max_frames)
    n_pairs = len(cache.pairs(cfg.min_gap, cfg.max_gap))
    if args.epochs is not None:
        cfg.steps = max(1, round(args.epochs * steps_per_epoch(n_pairs, cfg.batch_size)))
    elif args.steps is not None:
        cfg.steps = args.steps
    print(f"train-pose: {len(seqs)} sequence(s), {sum(len(f) for f in cache.frames)} frames, {n_pairs} pairs, "
          f"{cfg.steps} steps of {cfg.batch_size} at {cfg.size[0]}x{cfg.size[1]}")
    res = train_pose(seqs, cfg, out=args.out, resume=args.resume, progress=not args.no_progress, cache=cache)
    last = res.history[-1] if res.history else {}
    print(f"train-pose: step {res.step}, loss {last.get('loss', float('nan')):.4f} "
          f"(photometric {last.get('photo', float('nan')):.4f}), median step {res.median_step_s:.3f} s, "
          f"{res.seconds:.0f} s; wrote {args.out}")
    return 0
