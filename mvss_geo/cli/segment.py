"""`mvss segment`: label every frame of an RGB-D sequence (any reader) and write label + overlay PNGs."""
from __future__ import annotations

import argparse
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequence", help="sequence folder (any layout open_sequence reads)")
    p.add_argument("--out", required=True, help="output folder: labels/NAME.png and overlay/NAME.png per frame")
    p.add_argument("--method", choices=("net", "geometric"), default="net",
                   help="net: embedding network + mean shift; geometric: table plane + Euclidean clustering")
    p.add_argument("--weights", help="segmentation checkpoint (default: the shipped adapt/weights/seg_small_pretrain.pt)")
    p.add_argument("--layout", default="auto", help="reader layout (auto, graspnet, 7scenes, tum, folder)")
    p.add_argument("--scene", type=int, help="scene id when SEQUENCE is a GraspNet root")
    p.add_argument("--every", type=int, default=1, help="segment every N-th frame")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (net)")


def make_segmenter(method: str, weights: str | None, threads: int = 1, clustering: dict | None = None):
    """The segmenter of --method/--weights (shared with eval-seg); imports torch only for the network.

    clustering: mean-shift options overriding the checkpoint's (e.g. {"min_valid_fraction": 0.5}).
    """
    if method == "geometric":
        from mvss_geo.geometric_segmenter import GeometricSegmenter

        return GeometricSegmenter()
    import torch

    from adapt.checkpoint import load_segmenter

    torch.set_num_threads(max(1, threads))
    return load_segmenter(weights, **(clustering or {}))


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mvss_geo.datasets import open_sequence
    from mvss_geo.seg_eval import iter_frames, write_segmentation

    options = {} if args.scene is None else {"scene": args.scene}
    seq = open_sequence(args.sequence, args.layout, **options)
    seg = make_segmenter(args.method, args.weights, args.threads)
    n, objects, t_seg = 0, 0, 0.0
    total = len(range(0, len(seq), max(1, args.every)))
    if args.max_frames is not None:
        total = min(total, args.max_frames)
    for frame in tqdm(iter_frames([seq], args.every, args.max_frames), total=total, desc="segment", unit="frame"):
        t0 = time.perf_counter()
        labels = seg.segment(frame)
        t_seg += time.perf_counter() - t0
        write_segmentation(args.out, frame, labels)
        n += 1
        objects += int(labels.max())
    print(f"{n} frames of {seq.name or args.sequence} segmented ({args.method}): "
          f"{objects / max(n, 1):.1f} objects per frame, {1000 * t_seg / max(n, 1):.0f} ms per frame; "
          f"{args.out}/labels, {args.out}/overlay")
    return 0
