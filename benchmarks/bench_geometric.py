"""Time per frame of the geometric segmenter: the `--method geometric` reference at 640x480 and the
adaptation's geometric pseudo-labels at the network's 160x120.

    OMP_NUM_THREADS=1 python benchmarks/bench_geometric.py [--frames 8] [--repeats 3]

Frames: rendered synthetic target and clutter scenes (seed 0, 640x480) and the first frames of the real
sequences in ../shared/data where present. Prints, per source, the median wall time of
`GeometricSegmenter.segment` (its table plane by Open3D's RANSAC, stride 2) and of
`adapt.mvss.pseudo.geometric_pseudo_labels` (seeded numpy RANSAC, stride 1 at 160x120) with and without
its joining of an object's parts (`join_parts`), and the share of the first spent in the plane fit.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = ("7scenes-redkitchen", "tote-sample", "ucn-demo")


def sources(n: int) -> dict[str, list]:
    """{name: frames} of every source present."""
    from mvss_geo.datasets import open_sequence
    from mvss_geo.synth import SynthConfig, render_scene

    out = {d: render_scene(SynthConfig.for_domain(d), seed=0, frames=n) for d in ("target", "clutter")}
    for name in REAL:
        path = ROOT.parent / "shared" / "data" / name
        if path.is_dir():
            seq = open_sequence(path)
            out[name] = [seq[i] for i in range(min(n, len(seq)))]
    return out


def timed(fn, repeats: int) -> float:
    """Median seconds of `repeats` calls of fn()."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="frames per source")
    ap.add_argument("--repeats", type=int, default=3, help="calls per frame (the median is kept)")
    args = ap.parse_args()

    from adapt.mvss.pseudo import geometric_pseudo_labels
    from mvss_geo.geometric_segmenter import GeometricSegmenter
    from mvss_geo.geometry import depth_to_points
    from mvss_geo.resize import resize_rgbd

    seg = GeometricSegmenter()
    print("| source | frames | segment 640x480 ms | of it plane fit ms | pseudo-labels 160x120 ms | of it joining parts ms |")
    print("|---|---|---|---|---|---|")
    for name, frames in sources(args.frames).items():
        full, plane, small, unjoined = [], [], [], []
        for f in frames:
            depth = np.where(np.isfinite(f.depth_m), f.depth_m, 0).astype(np.float32)
            full.append(timed(lambda: seg.segment(f), args.repeats))
            points = depth_to_points(depth, f.K, stride=seg.stride)       # what segment() fits its plane to
            plane.append(timed(lambda: seg.fit_plane(points), args.repeats))
            _, d160, K160 = resize_rgbd(f.rgb, depth, f.K, (160, 120))    # a view at the network's size
            small.append(timed(lambda: geometric_pseudo_labels(d160, K160, seed=0), args.repeats))
            unjoined.append(timed(lambda: geometric_pseudo_labels(d160, K160, seed=0, join_parts=False), args.repeats))
        med = statistics.median
        print(f"| {name} | {len(frames)} | {1000 * med(full):.1f} | {1000 * med(plane):.1f} | {1000 * med(small):.1f} | "
              f"{1000 * (med(small) - med(unjoined)):.1f} |")


if __name__ == "__main__":
    main()
