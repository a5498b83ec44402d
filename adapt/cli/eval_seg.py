"""`mvss eval-seg`: Overlap and Boundary P/R/F (UCN protocol) of a segmenter on a split of a labelled dataset."""
from __future__ import annotations

import argparse

from mvss_geo.command_line import DEPTH_AS_STORED_HELP, INTRINSICS_HELP, positive_int

OUTPUTS = {"json": "file"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="GraspNet-layout root with splits.json (e.g. written by mvss synth), "
                                "or one labelled sequence folder")
    p.add_argument("--split", default="heldout", help="adapt, heldout, train or all (ignored for a single sequence)")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--method", choices=("net", "geometric"), default="net")
    p.add_argument("--weights", help="segmentation checkpoint (default: the shipped pretrained one)")
    p.add_argument("--every", type=positive_int, default=1, help="evaluate every N-th frame of each scene")
    p.add_argument("--max-frames", type=positive_int, help="at most this many frames per scene")
    p.add_argument("--name", help="row name in the printed table (default: method / weights)")
    p.add_argument("--json", help="write the scores (mean and per image) here")
    p.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (net)")
    p.add_argument("--device", default="cpu", help="where the network runs (net): cpu or cuda (cuda:N)")
    p.add_argument("--cluster", action="append", default=[], metavar="KEY=VALUE",
                   help="override a mean-shift option of the checkpoint (kappa, merge_dist, min_valid_fraction, ...)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from adapt.cli.segment import make_segmenter
    from mvss_geo.command_line import reader_options
    from mvss_geo.datasets import open_sequence
    from mvss_geo.seg_eval import TABLE_HEADER, evaluate_segmenter, split_sequences

    root = Path(args.data)
    options = reader_options(args.intrinsics, args.depth_as_stored)
    if (root / "scenes").is_dir():
        seqs = split_sequences(root, args.split, **options)
    else:
        seqs = [open_sequence(root, **options)]
    from mvss_geo.command_line import parse_key_values

    seg = make_segmenter(args.method, args.weights, args.threads, parse_key_values(args.cluster, "--cluster"),
                         device=args.device)
    res = evaluate_segmenter(seg, seqs, args.every, args.max_frames)
    name = args.name or (args.method if args.method == "geometric" else Path(args.weights or "seg_small_pretrain.pt").stem)
    print(f"{res.scores.n_images} images of {len(seqs)} scene(s), split {args.split}, "
          f"{1000 * res.seconds_per_frame:.0f} ms per frame")
    print(TABLE_HEADER)
    print(res.table_row(name))
    s = res.scores
    print(f"objects: {s.n_gt} GT, {s.n_pred} predicted; share of GT objects with F > 0.75: {100 * s.share_f75:.1f} %")
    if args.json:
        from mvss_geo.io_utils import atomic_write_json

        atomic_write_json(args.json, {"name": name, "data": str(root), "split": args.split, "every": args.every,
                                      "method": args.method, "weights": args.weights, "cluster_overrides": args.cluster,
                                      "mean": s.as_dict(),
                                      "seconds_per_frame": res.seconds_per_frame,
                                      "per_image": [dict(frame=n, **p.as_dict()) for n, p in
                                                    zip(res.names, res.per_image)]})
    return 0
