"""`mvss adapt SEQUENCE... --pose NAME --weights CKPT --out DIR`: one online MVSS pass, no labels used."""
from __future__ import annotations

import argparse

from mvss_geo.command_line import INTRINSICS_HELP, nonnegative_int, positive_int

OUTPUTS = {"out": "folder"}
POSES = ("gt", "posegraph", "rgbd", "icp", "kiss", "model", "sfm")


def add_adapt_options(p: argparse.ArgumentParser) -> None:
    """Options shared by `adapt`, `compare` and `demo` (the AdaptConfig knobs)."""
    g = p.add_argument_group("adaptation")
    g.add_argument("--pose", default="posegraph", help=f"pose source: {' | '.join(POSES)} (or any odometry backend)")
    g.add_argument("--pose-check", choices=("trajectory", "fb"), default="trajectory",
                   help="pair validity: the trajectory's own flags, or the paper's forward-backward re-registration")
    g.add_argument("-o", "--pose-option", action="append", default=[], metavar="KEY=VALUE",
                   help="option of the pose source (AdaptConfig.pose_options), repeatable; values parsed as JSON "
                        "(int, float, true/false, lists), else text, as `odometry run -o`. E.g. --pose sfm "
                        "-o weights=pose.pt -o pretrain_steps=300, or --pose rgbd -o downsample=2; "
                        "an unknown key is an error naming it")
    g.add_argument("--gap", type=positive_int, default=10, help="frames between reference and target")
    g.add_argument("--stride", type=positive_int, default=1, help="frames between successive reference frames")
    g.add_argument("--order", choices=("sequential", "interleaved"), default="sequential",  # adapt.mvss.pairs.ORDERS
                   help="several sequences: one after the other (paper) or one pair of each in turn")
    g.add_argument("--max-pairs", type=positive_int, default=None, help="at most this many pairs per sequence (evenly thinned)")
    g.add_argument("--lr", type=float, default=None, help="Adam learning rate; if omitted: AdaptConfig.lr")
    g.add_argument("--no-mvss", action="store_true", help="ablation: drop L_mvss")
    g.add_argument("--no-dense", action="store_true", help="ablation: drop L_dense")
    g.add_argument("--no-intra", action="store_true", help="ablation: drop L_intra")
    g.add_argument("--inter", type=float, default=None, metavar="W",
                   help="add UCN's inter-cluster loss on the associated pseudo-labels with weight W (paper: off)")
    g.add_argument("--iou-direction", choices=("both", "rt", "tr", "min"), default="both",
                   help="IoU of the association: both directions (paper) or r->t only (published code)")
    g.add_argument("--pl-merge-dist", type=float, default=None,
                   help="mean-shift merge distance for the pseudo-labels only (default: the checkpoint's)")
    g.add_argument("--table-prior", action="store_true",
                   help="pseudo-label segments lying mostly on the dominant (table) plane become background")
    g.add_argument("--pseudo-labels", choices=("network", "geometric", "oracle"), default="network",
                   help="pseudo-labels of each view: the network's own mean-shift clusters (paper) or the "
                        "geometric segmentation of its depth (table plane + 3D clustering; not in the paper); oracle = "
                        "the ground-truth labels, a diagnostic ceiling that is not self-supervised")
    g.add_argument("--paper-losses", action="store_true",
                   help="the paper's losses exactly: no background intra term, no background anchors in L_dense, "
                        "no ignoring of raised background (this repository's defaults add them: docs/adaptation.md)")
    g.add_argument("--background-intra", type=float, default=None, metavar="W",
                   help="weight of the extra intra-cluster loss on the background pixels (default 10, scaled by "
                        "min(1, table share / 0.8) per pair: --adapt-option background_intra_full_share=0 keeps it "
                        "constant; 0 = off)")
    g.add_argument("--background-ignore-above", type=float, default=None, metavar="M",
                   help="pseudo-label background pixels more than M metres above the table plane are ignored "
                        "(default 0.02; 0 = off)")
    g.add_argument("--ema-teacher", type=float, default=None, metavar="MOMENTUM",
                   help="pseudo-labels from an EMA copy of the network with this momentum (off by default)")
    g.add_argument("--adapt-option", action="append", default=[], metavar="KEY=VALUE",
                   help="any other AdaptConfig option (JSON values), repeatable, applied last, e.g. "
                        "--adapt-option background_ignore_both_sides=true; an unknown key is an error")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--threads", type=positive_int, default=None, help="torch threads; if omitted: torch's")


def config_from_args(args: argparse.Namespace, **extra):
    from adapt.mvss.config import AdaptConfig

    kw = dict(pose=args.pose, pose_check=args.pose_check, gap=args.gap, stride=args.stride,
              max_pairs_per_sequence=args.max_pairs, order=args.order, iou_direction=args.iou_direction, seed=args.seed)
    if args.lr is not None:
        kw["lr"] = args.lr
    if args.no_mvss:
        kw["w_mvss"] = 0.0
    if args.no_dense:
        kw["w_dense"] = 0.0
    if args.no_intra:
        kw["w_intra"] = 0.0
    if getattr(args, "inter", None) is not None:
        kw["w_inter"] = args.inter
    if getattr(args, "table_prior", False):
        kw["table_prior"] = True
    if getattr(args, "pseudo_labels", "network") != "network":
        kw["pseudo_labels"] = args.pseudo_labels
    if getattr(args, "pl_merge_dist", None) is not None:
        kw["pseudo_label_clustering"] = {"merge_dist": args.pl_merge_dist}
    if getattr(args, "paper_losses", False):
        from adapt.mvss.config import PAPER_OVERRIDES

        kw.update(PAPER_OVERRIDES)
    for flag, key in (("background_intra", "w_intra_background"), ("background_ignore_above", "background_ignore_above_m"),
                      ("ema_teacher", "ema_teacher")):
        if getattr(args, flag, None) is not None:
            kw[key] = getattr(args, flag)
    if getattr(args, "pose_option", None):
        from mvss_geo.command_line import parse_key_values

        kw["pose_options"] = parse_key_values(args.pose_option, "--pose-option")
    if getattr(args, "adapt_option", None):
        from mvss_geo.command_line import parse_key_values

        kw.update(parse_key_values(args.adapt_option, "--adapt-option"))
    kw.update(extra)
    return AdaptConfig.from_dict(kw)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE", help="RGB-D sequence folders (any layout open_sequence reads)")
    p.add_argument("--weights", default=None, help="segmentation checkpoint to adapt; if omitted: the shipped pretrained one")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, log.jsonl, config.json, summary.json, "
                   "run.json (inputs, options, status: docs/run-folders.md)")
    p.add_argument("--frames", default=None, help="frame range START:STOP[:STEP] of each sequence; if omitted: all")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--checkpoint-every", type=nonnegative_int, default=50,
                   help="steps between checkpoints (0: only at the end)")
    p.add_argument("--no-resume", action="store_true",
                   help="start over even if OUT has a checkpoint (same inputs and options only: see --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear OUT first when it holds a run of other sequences, weights, frames or options")
    p.add_argument("--no-progress", action="store_true")
    add_adapt_options(p)


def open_sequences(paths, frames: str | None, intrinsics: str | None = None):
    """The sequences of `paths` (frames START:STOP[:STEP] of each, K of --intrinsics where given)."""
    from mvss_geo.command_line import reader_options
    from mvss_geo.datasets import SubsetSequence, open_sequence
    from mvss_geo.errors import ConfigError

    options = reader_options(intrinsics)
    seqs = [open_sequence(p, **options) for p in paths]
    if frames:
        try:
            parts = [int(x) if x.strip() else None for x in frames.split(":")]
        except ValueError:
            parts = []
        if not 1 <= len(parts) <= 3 or (len(parts) == 3 and parts[2] is not None and parts[2] < 1):
            raise ConfigError(f"--frames {frames!r}: expected START:STOP[:STEP] (integers, STEP >= 1)")
        if len(parts) == 1:
            parts = [parts[0], None]
        seqs = [SubsetSequence(s, range(len(s))[slice(*parts)]) for s in seqs]
    return seqs


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.checkpoint import load_segmenter
    from adapt.mvss.trainer import adapt

    if args.threads:
        torch.set_num_threads(args.threads)
    seqs = open_sequences(args.sequences, args.frames, args.intrinsics)
    cfg = config_from_args(args, checkpoint_every=args.checkpoint_every)
    manifest = claim_run_dir(args, seqs, cfg)
    with manifest:
        seg = load_segmenter(args.weights)
        res = adapt(seqs, seg, cfg, out_dir=args.out, resume=not args.no_resume, progress=not args.no_progress,
                    meta={"command": "mvss adapt", "sequences": [str(s.path) for s in seqs], "weights": args.weights})
        check_trained(res, manifest, args.out)
    d = res.as_dict()
    print(f"pairs {d['steps']}: trained {d['trained']}, skipped (pose check) {d['skipped_pose']}, "
          f"no match {d['skipped_no_match']}, mean matched objects {d['mean_matched']:.2f}")
    print(f"{d['pairs_per_second']:.2f} pairs/s, peak memory {d['peak_rss_mb']:.0f} MB; seconds by stage: "
          + ", ".join(f"{k} {v:.1f}" for k, v in d["seconds_by_stage"].items()))
    print(f"adapted checkpoint: {args.out}/checkpoint.pt (use it as --weights of mvss segment / eval-seg)")
    return 0


def claim_run_dir(args: argparse.Namespace, seqs, cfg):
    """The run manifest of OUT (mvss_geo.run_manifest), checked before the library touches the folder:
    a folder of other sequences, weights, frames or options stops here, unchanged."""
    from mvss_geo.cli.segment import weights_input
    from mvss_geo.run_manifest import prepare_run_dir, sequence_fingerprint

    options = cfg.to_dict()
    every = options.pop("checkpoint_every", None)  # when checkpoints are saved, not what is trained
    inputs = {"sequences": [sequence_fingerprint(s) for s in seqs], "frames": args.frames,
              "weights": weights_input(args.weights)}
    return prepare_run_dir(args.out, "mvss adapt", inputs, options, overwrite=args.overwrite,
                           info={"checkpoint_every": every})


def check_trained(res, manifest, out) -> None:
    """Zero trained pairs is an error (exit 1) that says why; the manifest records it as failed."""
    from mvss_geo.errors import DataError

    if res.trained > 0:
        return
    msg = (f"adapt: no pair was trained: of {res.steps} pair(s), {res.skipped_pose} had no reliable pose "
           f"(the pose check failed) and {res.skipped_no_match} no matched objects (no valid depth, or no object "
           f"seen in both views); {out}/checkpoint.pt is not an adapted network")
    manifest.fail(msg)
    raise DataError(msg)
