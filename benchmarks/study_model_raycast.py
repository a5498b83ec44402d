"""Is Open3D's TSDF raycast where the fused depth put the surface, and does compensating it help tracking?

1. Fuses single frames of a sequence into `odometry.model.ModelTracking`'s TSDF at their ground-truth
   pose and raycasts them back from that pose, with the raycast camera moved by 0 / +-0.5 voxel per world
   axis: prints the signed median (raycast - input depth) and the mean |error| of the inliers (< 3 cm).
2. Fuses `--fuse` consecutive ground-truth-posed frames, tracks the frame `--ahead` frames later
   against the raycast and prints the median / mean translation error against the ground truth, for
   `raycast_offset_voxels` 0 (Open3D as is) and 0.5 (the default).

    OMP_NUM_THREADS=1 python benchmarks/study_model_raycast.py --sequence kitchen
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_odometry as bench  # noqa: E402


def single_frame_bias(seq, index: int, voxel: float, shift: float) -> tuple[float, float]:
    from odometry.model import ModelTracking

    depth, r = ModelTracking(voxel_size=voxel, raycast_offset_voxels=shift).fused_raycast_depth(
        seq[index], seq.gt_poses[index])
    ok = (depth > 0) & (r > 0)
    e = (r - depth)[ok]
    return float(np.median(e)), float(np.abs(e[np.abs(e) < 0.03]).mean())


def tracking_error(seq, start: int, fuse: int, ahead: int, offset: float) -> float:
    from mvss_geo.geometry import se3_inv
    from odometry.model import ModelTracking
    from odometry.prep import prepare

    gt = np.asarray(seq.gt_poses, dtype=np.float64)
    src = ModelTracking(raycast_offset_voxels=offset)
    with src._quiet():
        model = inp = ray = None
        for j in range(start, start + fuse):
            f = prepare(seq[j], 1, src.depth_max)
            if model is None:
                model = src._model(gt[j])
                inp, ray = src._frames(*f.depth_m.shape, f.K)
            src._set(inp, f)
            src._fuse_and_raycast(model, inp, ray, j, gt[j])
        last = start + fuse - 1
        f = prepare(seq[last + ahead], 1, src.depth_max)
        src._set(inp, f)
        rel = src._track_one(model, inp, ray, ahead, f.valid_fraction)
    if not rel.valid:
        return float("nan")
    return float(np.linalg.norm((se3_inv(gt[last + ahead]) @ gt[last] @ rel.T_b_a)[:3, 3]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequence", default="kitchen", help="a bench_odometry sequence with ground truth")
    p.add_argument("--frames", default="0,150", help="frames of the single-frame check")
    p.add_argument("--every", type=int, default=15, help="start frame spacing of the tracking check")
    p.add_argument("--fuse", type=int, default=4)
    p.add_argument("--ahead", type=int, default=4)
    args = p.parse_args()
    from odometry.base import open3d_threads

    seq = bench.load_sequence(args.sequence, bench.ROOT / "runs" / "odometry" / "synth_target", False)
    with open3d_threads(1):
        print("single frame fused and raycast at its own pose (signed median / inlier mean |error|, mm)")
        for i in (int(x) for x in args.frames.split(",")):
            if i >= len(seq):
                continue
            for voxel in (0.005, 0.01, 0.02):
                row = [f"shift {s:+.1f}: " + "%+.2f / %.2f" % tuple(1000 * v for v in single_frame_bias(seq, i, voxel, s))
                       for s in (-0.5, 0.0, 0.5)]
                print(f"  frame {i} voxel {voxel * 100:.1f} cm | " + " | ".join(row))
        print(f"tracking frame t+{args.ahead} against {args.fuse} ground-truth-fused frames (translation error, mm)")
        starts = range(0, len(seq) - args.fuse - args.ahead, args.every)
        for offset in (0.0, 0.5):
            e = np.array([tracking_error(seq, s, args.fuse, args.ahead, offset) for s in starts]) * 1000
            print(f"  raycast_offset_voxels {offset}: median {np.nanmedian(e):.2f}  mean {np.nanmean(e):.2f}  "
                  f"pairs {np.isfinite(e).sum()}/{len(e)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
