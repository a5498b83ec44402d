"""`mvss segment`: label every frame of an RGB-D sequence (any reader) and write label + overlay PNGs."""
from __future__ import annotations

import argparse
import sys
import time
from typing import Optional

from mvss_geo.command_line import DEPTH_AS_STORED_HELP, INTRINSICS_HELP, positive_int

OUTPUTS = {"out": "folder"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequence", help="sequence folder (any layout open_sequence reads)")
    p.add_argument("--out", required=True, help="output folder: labels/NAME.png and overlay/NAME.png per frame, "
                   "run.json (inputs, options, status: docs/run-folders.md)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear --out first when it holds a run of other inputs or options")
    p.add_argument("--method", choices=("net", "geometric"), default="net",
                   help="net: embedding network + mean shift; geometric: table plane + Euclidean clustering")
    p.add_argument("--weights", help="segmentation checkpoint (default: the shipped adapt/weights/seg_small_pretrain.pt)")
    p.add_argument("--layout", default="auto", help="reader layout (auto, graspnet, 7scenes, tum, folder)")
    p.add_argument("--scene", type=int, help="scene id when SEQUENCE is a GraspNet root")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--every", type=positive_int, default=1, help="segment every N-th frame")
    p.add_argument("--max-frames", type=positive_int, help="stop after this many frames")
    p.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (net)")
    p.add_argument("--device", default="cpu", help="where the network runs (net): cpu or cuda (cuda:N); "
                   "mean-shift clustering runs on the CPU")


def weights_input(weights: Optional[str]) -> dict:
    """Manifest entry of a segmentation checkpoint (the shipped one when `weights` is None)."""
    from mvss_geo.run_manifest import file_input

    if weights is None:
        from adapt.checkpoint import DEFAULT_WEIGHTS

        weights = DEFAULT_WEIGHTS
    return file_input(weights)


def make_segmenter(method: str, weights: str | None, threads: int = 1, clustering: dict | None = None,
                   device: str = "cpu"):
    """The segmenter of --method/--weights (shared with eval-seg); imports torch only for the network.

    clustering: mean-shift options overriding the checkpoint's (e.g. {"min_valid_fraction": 0.5}).
    device: where the network runs (--device).
    """
    if method == "geometric":
        from mvss_geo.geometric_segmenter import GeometricSegmenter

        return GeometricSegmenter()
    import torch

    from adapt.checkpoint import load_segmenter

    torch.set_num_threads(max(1, threads))
    return load_segmenter(weights, **(clustering or {})).to(device)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mvss_geo.command_line import reader_options
    from mvss_geo.datasets import open_sequence
    from mvss_geo.run_manifest import prepare_run_dir, sequence_fingerprint
    from mvss_geo.seg_eval import iter_frames, write_segmentation

    if args.method == "net":
        from adapt.segmenter import torch_device

        torch_device(args.device)   # before the run folder is claimed
    options = {} if args.scene is None else {"scene": args.scene}
    seq = open_sequence(args.sequence, args.layout, **options, **reader_options(args.intrinsics, args.depth_as_stored))
    inputs = {"sequence": sequence_fingerprint(seq)}
    if args.method == "net":
        inputs["weights"] = weights_input(args.weights)
    manifest = prepare_run_dir(args.out, "mvss segment", inputs,
                               {"method": args.method, "every": args.every, "max_frames": args.max_frames,
                                "layout": args.layout, "scene": args.scene},
                               overwrite=args.overwrite, info={"threads": args.threads})
    with manifest:
        seg = make_segmenter(args.method, args.weights, args.threads, device=args.device)
        n, objects, t_seg, no_depth, empty = 0, 0, 0.0, 0, 0
        total = len(range(0, len(seq), args.every))
        if args.max_frames is not None:
            total = min(total, args.max_frames)
        for frame in tqdm(iter_frames([seq], args.every, args.max_frames), total=total, desc="segment", unit="frame"):
            t0 = time.perf_counter()
            labels = seg.segment(frame)
            t_seg += time.perf_counter() - t0
            write_segmentation(args.out, frame, labels)
            n += 1
            objects += int(labels.max())
            no_depth += not bool((frame.depth_m > 0).any())
            empty += not bool(labels.max() > 0)
        manifest.finish(frames=n, objects_per_frame=objects / max(n, 1), frames_without_depth=no_depth,
                        empty_frames=empty)
    print(f"{n} frames of {seq.name or args.sequence} segmented ({args.method}): "
          f"{objects / max(n, 1):.1f} objects per frame, {1000 * t_seg / max(n, 1):.0f} ms per frame; "
          f"{args.out}/labels, {args.out}/overlay")
    if no_depth:
        print(f"warning: {no_depth} of {n} frames have no valid depth (every pixel 0 or invalid): their "
              f"segmentation is empty", file=sys.stderr)
    if empty == n:
        print(f"warning: the segmentation is empty: no object found in any of the {n} frames", file=sys.stderr)
    elif empty > no_depth:
        print(f"warning: {empty} of {n} frames have an empty segmentation", file=sys.stderr)
    return 0
