"""How much of each view is table? The share that scales MVSS's background weight (`background_intra_full_share`).

For every `--every`-th frame of each sequence (depth at ~160 px wide, as cheap as the trainer's): the share
of valid pixels within 1.2 cm of the frame's RANSAC plane (`adapt.mvss.pseudo.plane_share`), and the shares
more than 2 cm in front of / behind it. Prints the mean and the minimum on-plane share per sequence.

    OMP_NUM_THREADS=1 python benchmarks/study_plane_share.py ../shared/data/7scenes-redkitchen \
        ../shared/data/tote-sample runs/seg/target/scenes/scene_0100/kinect --every 16
"""
from __future__ import annotations

import argparse

import numpy as np


def shares(frame) -> tuple[float, float, float]:
    from adapt.mvss.pseudo import plane_height, plane_share
    from odometry.prep import downsample_frame

    _, depth, K = downsample_frame(frame.rgb, frame.depth_m, frame.K, max(1, frame.width // 160))
    height = plane_height(depth, K)
    if height is None:
        return 0.0, 0.0, 0.0
    h = height[np.isfinite(height)]
    return plane_share(height), float((h > 0.02).mean()), float((h < -0.02).mean())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sequences", nargs="+", help="RGB-D sequence folders (any layout open_sequence reads)")
    p.add_argument("--every", type=int, default=16)
    args = p.parse_args()
    from mvss_geo.datasets import open_sequence

    for path in args.sequences:
        seq = open_sequence(path)
        r = np.array([shares(seq[i]) for i in range(0, len(seq), args.every)])
        print(f"{path}: on the plane {r[:, 0].mean():.2f} (min {r[:, 0].min():.2f}), in front {r[:, 1].mean():.2f}, "
              f"behind {r[:, 2].mean():.2f}  ({len(r)} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
