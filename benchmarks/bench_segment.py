"""Inference time of one 640x480 frame: embedding (small network at its input size) + mean-shift clustering.

    python benchmarks/bench_segment.py [--weights CKPT] [--threads 1] [--repeats 10]

Prints the median wall time per frame of Segmenter.segment (resize, network, clustering,
nearest upsampling to 640x480) and of its two parts. Uses a real 640x480 frame of
../shared/data/ucn-demo when present, else a rendered synthetic target frame.
The target is < 0.5 s per frame on 2 CPU cores.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def load_frame():
    demo = ROOT.parent / "shared" / "data" / "ucn-demo"
    if demo.is_dir():
        from mvss_geo.datasets import open_sequence

        frame = open_sequence(demo)[0]
        if (frame.width, frame.height) == (640, 480):
            return frame, f"{demo.name}/{frame.name}"
    from mvss_geo.synth import SynthConfig, render_scene

    return render_scene(SynthConfig.for_domain("target"), seed=0, frames=1)[0], "synthetic target frame"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped pretrained one, else a random small net)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: the shared 2-core machine; 2 threads under load spin-wait)")
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from adapt.checkpoint import DEFAULT_WEIGHTS, load_segmenter
    from adapt.networks import build_network
    from adapt.preprocess import frames_to_batch
    from adapt.segmenter import Segmenter

    if args.weights or DEFAULT_WEIGHTS.is_file():
        seg = load_segmenter(args.weights)
        what = args.weights or DEFAULT_WEIGHTS.name
    else:
        torch.manual_seed(0)
        seg = Segmenter(build_network("small").eval())
        what = "random small network (no checkpoint)"
    frame, name = load_frame()
    seg.segment(frame)  # warm-up
    total, embed, cluster = [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        labels = seg.segment(frame)
        total.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        b = frames_to_batch([frame], seg.size)
        emb = seg.embed_tensors(b["rgb"], b["xyz"])
        t1 = time.perf_counter()
        seg.cluster(emb[0], b["valid"][0])
        t2 = time.perf_counter()
        embed.append(t1 - t0)
        cluster.append(t2 - t1)
    med = statistics.median
    print(f"frame: {name} ({frame.width}x{frame.height}); segmenter: {what}, network input "
          f"{seg.size[0]}x{seg.size[1]}, {args.threads} thread(s), {args.repeats} repeats")
    print(f"median per frame: total {1000 * med(total):.0f} ms (preprocess + embed {1000 * med(embed):.0f} ms, "
          f"cluster {1000 * med(cluster):.0f} ms); {int(labels.max())} objects")


if __name__ == "__main__":
    main()
