"""Cost of filling the one-pixel gaps of lattice depth (mvss_geo.depth_gaps) on the tote sample's frames.

    OMP_NUM_THREADS=1 python benchmarks/bench_depth_gaps.py [--repeats 20]

prints the median milliseconds per 640x480 frame of reading the depth PNG, measuring its gap share and
filling its gaps, and the filled share of valid pixels.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MVSS_SHARED_DATA", ROOT.parent / "shared" / "data"))


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def main() -> None:
    from mvss_geo.datasets.base import read_depth
    from mvss_geo.datasets.sevenscenes import INVALID_DEPTH
    from mvss_geo.depth_gaps import fill_gaps, gap_share

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per frame and step")
    ap.add_argument("--frames", type=int, default=5, help="tote frames to time")
    args = ap.parse_args()
    paths = sorted((SHARED / "tote-sample").glob("*.depth.png"))[: args.frames]
    if not paths:
        raise SystemExit(f"no tote depth frames under {SHARED / 'tote-sample'}")
    rows = []
    for p in paths:
        d = read_depth(p, 1000.0, INVALID_DEPTH)
        rows.append((median_ms(lambda: read_depth(p, 1000.0, INVALID_DEPTH), args.repeats),
                     median_ms(lambda: gap_share(d), args.repeats), median_ms(lambda: fill_gaps(d), args.repeats),
                     float((d > 0).mean()), float((fill_gaps(d) > 0).mean())))
    r = np.median(np.array(rows), axis=0)
    print(f"{len(paths)} tote frames, 640x480, medians: read depth {r[0]:.1f} ms, gap share {r[1]:.1f} ms, "
          f"fill {r[2]:.1f} ms; valid depth {100 * r[3]:.0f} % -> {100 * r[4]:.0f} %")


if __name__ == "__main__":
    main()
