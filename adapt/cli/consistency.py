"""`mvss consistency SEQUENCE...`: label-free multi-view consistency score, optionally before/after adapting."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from adapt.cli.adapt import add_adapt_options, config_from_args, open_sequences
from mvss_geo.command_line import DEPTH_AS_STORED_HELP, INTRINSICS_HELP, pose_source_names, positive_int

OUTPUTS = {"out": "file", "adapt_out": "folder"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE", help="RGB-D sequence folders (labels not needed)")
    p.add_argument("--weights", action="append", default=None,
                   help="checkpoint(s) to score (repeatable; default: the shipped pretrained one)")
    p.add_argument("--frames", default=None, help="frame range START:STOP[:STEP] of each sequence")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--score-poses", default="sequence",
                   help="poses used to score: 'sequence' (the sequence's own poses) or a pose backend: "
                        + " | ".join(n for n in pose_source_names() if n != "gt"))
    p.add_argument("--score-stride", type=positive_int, default=5, help="score every N-th pair")
    p.add_argument("--adapt-out", default=None,
                   help="also adapt the first --weights on the sequences (options below) into this folder, score "
                        "the adapted network and write overlays of 3 frames per sequence, before | after, to "
                        "ADAPT_OUT/overlays")
    p.add_argument("--out", default=None, help="write the scores as JSON here")
    add_adapt_options(p)


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.checkpoint import load_segmenter
    from adapt.mvss.report import overlay_indices, write_overlays
    from adapt.mvss.trainer import adapt
    from mvss_geo.consistency import sequence_consistency
    from mvss_geo.io_utils import atomic_write_json

    if args.threads:
        torch.set_num_threads(args.threads)
    seqs = open_sequences(args.sequences, args.frames, args.intrinsics, args.depth_as_stored)
    poses = []
    for s in seqs:
        if args.score_poses == "sequence":
            poses.append(s.gt_poses)
        else:
            from odometry.registry import create

            poses.append(create(args.score_poses).track(s).T_world_cam)
    cfg = config_from_args(args, checkpoint_every=0)
    weights = args.weights or [None]
    scored = [(w or "pretrained (shipped)", load_segmenter(w)) for w in weights]
    if args.adapt_out:
        seg = load_segmenter(weights[0])
        adapt(seqs, seg, cfg, out_dir=args.adapt_out, resume=False,
              progress=True, meta={"command": "mvss consistency --adapt-out"})
        scored.append((f"adapted ({args.adapt_out}/checkpoint.pt, pose {cfg.pose})", seg))
        for s in seqs:
            frames = [s[i] for i in overlay_indices(s)]
            paths = write_overlays(seg, s, Path(args.adapt_out) / "overlays", before=scored[0][1].segment_batch(frames),
                                   names=("before", "after"))
            print(f"overlays: {', '.join(paths)}", flush=True)
    results = []
    for name, seg in scored:
        for s, T in zip(seqs, poses):
            r = sequence_consistency(s, seg.segment, T, gap=cfg.gap, stride=args.score_stride)
            results.append({"weights": name, "sequence": str(s.path), **r.as_dict()})
            score = (f"{100 * r.score:.1f} %" if math.isfinite(r.score)
                     else "undefined (no predicted object on any co-visible pixel)")
            print(f"{name}: {s.path}: consistency {score} over {len(r.pairs)} pairs "
                  f"(mean matched objects {r.mean_matched:.1f})", flush=True)
    if args.out:
        atomic_write_json(args.out, {"results": results})
    return 0
