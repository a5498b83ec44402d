"""`mvss pose-curve`: ATE of the learned pose against the number of training frames (paper Fig. 4)."""
from __future__ import annotations

import argparse
from pathlib import Path

from adapt.cli.train_pose import add_pose_model_arguments
from mvss_geo.command_line import DEPTH_AS_STORED_HELP, INTRINSICS_HELP

OUTPUTS = {"out": "file", "save_last": "file"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from adapt.pose.config import PoseLossConfig, PoseTrainConfig

    cfg, loss = PoseTrainConfig(), PoseLossConfig()
    p.add_argument("sequence", metavar="SEQUENCE", help="RGB-D sequence with ground truth (folder or synth:SEED[:FRAMES])")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--prefixes", default="25,50,100,200", help="comma-separated numbers of training frames")
    p.add_argument("--out", required=True, help="PNG to write; the numbers go to the same name with .json")
    p.add_argument("--steps", type=int, default=500, help="optimiser steps per prefix (the same for all)")
    p.add_argument("--mode", choices=("fresh", "online"), default="fresh",
                   help="fresh: a new network per prefix; online: one network continued on each longer prefix")
    p.add_argument("--keyframe-stride", type=int, default=8, help="keyframe stride of the tracking that is scored")
    p.add_argument("--eval", default=None, metavar="START:STOP[:STEP]", help="frames to score (default: all)")
    p.add_argument("--size", default="{}x{}".format(*cfg.size), help="network input WIDTHxHEIGHT")
    p.add_argument("--batch-size", type=int, default=cfg.batch_size)
    p.add_argument("--lr", type=float, default=cfg.lr)
    p.add_argument("--max-gap", type=int, default=cfg.max_gap)
    p.add_argument("--photometric", choices=("l1", "ssim"), default=loss.photometric)
    p.add_argument("--auto-mask", action="store_true")
    p.add_argument("--no-exp", action="store_true", help="no explainability mask (plain photometric loss)")
    add_pose_model_arguments(p)
    p.add_argument("--train", nargs="+", default=None, metavar="SPEC",
                   help="train on these sequences instead (prefix N: N frames in all, the first N // k of each of "
                        "the k) and only score SEQUENCE: held-out evaluation")
    p.add_argument("--save-last", default=None, metavar="PT", help="write the largest prefix's network (a checkpoint)")
    p.add_argument("--seed", type=int, default=cfg.seed)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.pose.curve import plot_curve, pose_curve
    from adapt.pose.losses import PoseLossConfig
    from adapt.pose.sequences import open_pose_sequence
    from adapt.pose.train import PoseTrainConfig
    from adapt.cli.train_pose import parse_size
    from mvss_geo.command_line import parse_frame_range, reader_options
    from mvss_geo.errors import ConfigError
    from mvss_geo.io_utils import atomic_write_json

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        prefixes = [int(x) for x in args.prefixes.split(",") if x.strip()]
    except ValueError as exc:
        raise ConfigError(f"--prefixes must be comma-separated integers, got {args.prefixes!r}") from exc
    options = reader_options(args.intrinsics, args.depth_as_stored)
    seq = open_pose_sequence(args.sequence, **options)
    ev = range(len(seq))[parse_frame_range(args.eval, "--eval")] if args.eval else None
    train = [open_pose_sequence(s, **options) for s in args.train] if args.train else None
    cfg = PoseTrainConfig(size=parse_size(args.size), steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                      max_gap=args.max_gap, seed=args.seed, pivot=args.pivot, symmetric=args.symmetric,
                      output_exp=not args.no_exp,
                      loss=PoseLossConfig(photometric=args.photometric, auto_mask=args.auto_mask,
                                          use_exp=not args.no_exp))
    result = pose_curve(seq, prefixes, cfg, ev, progress=args.progress, mode=args.mode,
                        keyframe_stride=args.keyframe_stride, train_sequences=train, save_last=args.save_last)
    result["sequence"] = args.sequence
    result["train_sequences"] = args.train
    out = Path(args.out)
    atomic_write_json(out.with_suffix(".json"), result)
    where = f"trained on {len(train)} other sequence(s)" if train else args.mode
    plot_curve(result, out, title=f"{Path(args.sequence).name}: {result['eval_frames']} frames scored, {where}")
    print(f"pose-curve: identity {result['identity_ate_m'] * 100:.2f} cm, constvel {result['constvel_ate_m'] * 100:.2f} cm")
    for p in result["points"]:
        print(f"  {p['frames']:5d} frames, {p['steps']:5d} steps: ATE {p['ate_m'] * 100:.2f} cm ({p['invalid_frames']} flagged, {p['train_s']:.0f} s)")
    print(f"pose-curve: wrote {out} and {out.with_suffix('.json')}")
    return 0
