"""`mvss export-pose`: a small float16 inference copy of a pose checkpoint (what adapt/weights/ ships)."""
from __future__ import annotations

import argparse

OUTPUTS = {"dst": ("file", "DST")}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", help="checkpoint of mvss train-pose / pose-curve --save-last")
    p.add_argument("dst", help="inference copy to write (no optimiser state, no mask decoder)")
    p.add_argument("--note", default="", help="stored in the copy's config, e.g. the command that trained it")
    p.add_argument("--keyframe-stride", type=int, default=None,
                   help="default keyframe_stride of the sfm pose source (odometry and --pose sfm) stored in the copy")


def run(args: argparse.Namespace) -> int:
    from adapt.pose.checkpoint import export_pose_weights

    track = {"keyframe_stride": args.keyframe_stride} if args.keyframe_stride else None
    path = export_pose_weights(args.src, args.dst, args.note, track)
    print(f"export-pose: wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0
