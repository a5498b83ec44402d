"""`mvss adapt SEQUENCE... --pose NAME --weights CKPT --out DIR`: MVSS adaptation on the sequences, no labels used."""
from __future__ import annotations

import argparse

from mvss_geo.command_line import (DEPTH_AS_STORED_HELP, INTRINSICS_HELP, nonnegative_int, open_sequences,  # noqa: F401 (re-exported)
                                   pose_source_names, positive_int)

OUTPUTS = {"out": "folder"}
POSES = tuple(pose_source_names())


def add_adapt_options(p: argparse.ArgumentParser) -> None:
    """Options shared by `adapt`, `compare` and `demo` (the AdaptConfig knobs; defaults: AdaptConfig's)."""
    g = p.add_argument_group("adaptation (defaults: the measured recipe, docs/adaptation.md)")
    g.add_argument("--pose", default=None, help=f"pose source: {' | '.join(POSES)} (or any odometry backend); "
                                                "default posegraph")
    g.add_argument("--pose-check", choices=("trajectory", "fb"), default=None,
                   help="pair validity: the trajectory's own flags (default), or the paper's forward-backward "
                        "re-registration")
    g.add_argument("-o", "--pose-option", action="append", default=[], metavar="KEY=VALUE",
                   help="option of the pose source (AdaptConfig.pose_options), repeatable; values parsed as JSON "
                        "(int, float, true/false, lists), else text; the same names as `odometry run --backend NAME "
                        "-o`. E.g. --pose sfm -o weights=pose.pt -o self_train_steps=300 (docs/sfm.md); an unknown "
                        "key is an error naming it")
    g.add_argument("--schedule", choices=("shuffled", "paper"), default=None,
                   help="shuffled (default): the pairs of all sequences reshuffled every epoch, --pairs-per-step "
                        "pairs per step, warm-up + cosine learning rate, frozen teacher; paper: the paper's single "
                        "online pass (one pair per step in video order, the network's own clusters, lr 1e-5, "
                        "the paper's losses)")
    g.add_argument("--pairs-per-step", type=positive_int, default=None, help="frame pairs per optimiser step (default 4)")
    g.add_argument("--epochs", type=float, default=None, help="passes over all pairs (default 4)")
    g.add_argument("--steps", type=positive_int, default=None, help="optimiser steps (overrides --epochs)")
    g.add_argument("--gap", type=positive_int, default=None, help="frames between reference and target (default 10)")
    g.add_argument("--stride", type=positive_int, default=None, help="frames between successive reference frames (default 1)")
    g.add_argument("--max-pairs", type=positive_int, default=None, help="at most this many pairs per sequence (evenly thinned)")
    g.add_argument("--lr", type=float, default=None, help="peak Adam learning rate (default 1e-4)")
    g.add_argument("--pseudo-labels", choices=("network", "geometric", "fused", "oracle"), default=None,
                   help="fused (default): the teacher's clusters and the geometric segments fused over the video "
                        "in 3D; network: the teacher's clusters of each view (paper); geometric: table plane + 3D "
                        "clustering of each view's depth; oracle: the ground-truth labels (a diagnostic ceiling, "
                        "not self-supervised)")
    g.add_argument("--teacher", choices=("frozen", "ema", "student"), default=None,
                   help="network behind the pseudo-labels: frozen (default: as before adapting), ema (mean "
                        "teacher), student (the network being trained, as the paper)")
    g.add_argument("--no-mvss", action="store_true", help="ablation: drop L_mvss")
    g.add_argument("--no-dense", action="store_true", help="ablation: drop L_dense")
    g.add_argument("--no-intra", action="store_true", help="ablation: drop L_intra")
    g.add_argument("--iou-direction", choices=("both", "rt", "tr", "min"), default=None,
                   help="IoU of the association: both directions (paper, default) or r->t only (published code)")
    g.add_argument("--paper", action="store_true",
                   help="the paper's method exactly (AdaptConfig.paper(): --schedule paper with the paper's losses)")
    g.add_argument("--adapt-option", action="append", default=[], metavar="KEY=VALUE",
                   help="any other AdaptConfig option (JSON values), repeatable, applied last, e.g. "
                        "--adapt-option fusion_rounds=2; an unknown key is an error naming the known ones")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--threads", type=positive_int, default=None, help="torch threads; if omitted: torch's")


#: command-line flag -> AdaptConfig field, for the flags whose value is copied as given
_DIRECT = {"pose": "pose", "pose_check": "pose_check", "schedule": "schedule", "pairs_per_step": "pairs_per_step",
           "epochs": "epochs", "steps": "steps", "gap": "gap", "stride": "stride",
           "max_pairs": "max_pairs_per_sequence", "lr": "lr", "pseudo_labels": "pseudo_labels",
           "teacher": "teacher", "iou_direction": "iou_direction", "seed": "seed"}


def config_from_args(args: argparse.Namespace, **extra):
    """The AdaptConfig of parsed options: AdaptConfig's defaults (or the paper's with --paper), then the flags."""
    from adapt.mvss.config import PAPER_OVERRIDES, AdaptConfig

    kw = dict(PAPER_OVERRIDES) if getattr(args, "paper", False) else {}
    for flag, key in _DIRECT.items():
        if getattr(args, flag, None) is not None:
            kw[key] = getattr(args, flag)
    for flag, key in (("no_mvss", "w_mvss"), ("no_dense", "w_dense"), ("no_intra", "w_intra")):
        if getattr(args, flag, False):
            kw[key] = 0.0
    if getattr(args, "pose_option", None):
        from mvss_geo.command_line import parse_key_values

        kw["pose_options"] = parse_key_values(args.pose_option, "--pose-option")
        check_pose_options(kw.get("pose") or AdaptConfig.pose, kw["pose_options"])
    if getattr(args, "adapt_option", None):
        from mvss_geo.command_line import parse_key_values

        kw.update(parse_key_values(args.adapt_option, "--adapt-option"))
    kw.update(extra)
    return AdaptConfig.from_dict({**AdaptConfig().to_dict(), **kw})


def check_pose_options(pose: str, options: dict) -> None:
    """A ConfigError naming any option pose source `pose` does not take, before any work starts (the
    ground-truth source's own options are checked when it is built)."""
    if pose != "gt" and options:
        from odometry.registry import check_options

        check_options(pose, options)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE", help="RGB-D sequence folders (any layout open_sequence reads)")
    p.add_argument("--weights", default=None, help="segmentation checkpoint to adapt; if omitted: the shipped pretrained one")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, log.jsonl, config.json, summary.json, "
                   "run.json (inputs, options, status: docs/run-folders.md)")
    p.add_argument("--frames", default=None, help="frame range START:STOP[:STEP] of each sequence; if omitted: all")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--checkpoint-every", type=nonnegative_int, default=50,
                   help="steps between checkpoints (0: only at the end)")
    p.add_argument("--no-resume", action="store_true",
                   help="start over even if OUT has a checkpoint (same inputs and options only: see --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear OUT first when it holds a run of other sequences, weights, frames or options")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--device", default="cpu", help="where the network trains: cpu or cuda (cuda:N). Data-parallel over "
                   "N processes: `torchrun --nproc-per-node N -m adapt.cli adapt ...` (gloo on cpu, nccl on "
                   "cuda; docs/scale-out.md)")
    add_adapt_options(p)


def run(args: argparse.Namespace) -> int:
    import contextlib

    import torch

    from adapt.checkpoint import load_segmenter
    from adapt.mvss import distributed
    from adapt.mvss.trainer import adapt
    from adapt.segmenter import torch_device

    if args.threads:
        torch.set_num_threads(args.threads)
    torch_device(args.device)
    distributed.init_from_env(args.device)   # a process group only under torchrun (WORLD_SIZE > 1)
    writer = distributed.is_writer()
    try:
        seqs = open_sequences(args.sequences, args.frames, args.intrinsics, args.depth_as_stored)
        cfg = config_from_args(args, checkpoint_every=args.checkpoint_every)
        manifest = distributed.on_writer(lambda: claim_run_dir(args, seqs, cfg)) or contextlib.nullcontext()
        with manifest:
            seg = load_segmenter(args.weights)
            res = adapt(seqs, seg, cfg, out_dir=args.out, resume=not args.no_resume,
                        progress=not args.no_progress, device=args.device,
                        meta={"command": "mvss adapt", "sequences": [str(s.path) for s in seqs],
                              "weights": args.weights})
    finally:
        distributed.shutdown()
    if not writer:
        return 0
    d = res.as_dict()
    print(f"steps {d['steps']} over {d['pairs']} pairs: trained {d['trained']}, skipped (pose check) {d['skipped_pose']}, "
          f"no match {d['skipped_no_match']}, mean matched objects {d['mean_matched']:.2f}")
    print(f"{d['pairs_per_second']:.2f} pairs/s, peak memory {d['peak_rss_mb']:.0f} MB; seconds by stage: "
          + ", ".join(f"{k} {v:.1f}" for k, v in d["seconds_by_stage"].items()))
    print(f"adapted checkpoint: {args.out}/checkpoint.pt (use it as --weights of mvss segment / eval-seg)")
    return 0


def claim_run_dir(args: argparse.Namespace, seqs, cfg):
    """The run manifest of OUT (mvss_geo.run_manifest), checked before the library touches the folder:
    a folder of other sequences, weights, frames or options stops here, unchanged."""
    from adapt.cli.segment import weights_input
    from mvss_geo.run_manifest import prepare_run_dir, sequence_fingerprint

    options = cfg.to_dict()
    every = options.pop("checkpoint_every", None)  # when checkpoints are saved, not what is trained
    inputs = {"sequences": [sequence_fingerprint(s) for s in seqs], "frames": args.frames,
              "weights": weights_input(args.weights)}
    return prepare_run_dir(args.out, "mvss adapt", inputs, options, overwrite=args.overwrite,
                           info={"checkpoint_every": every})
