"""How do a photometric and a depth-only tracker err, and what does fusing them give?

Runs the `fusion` backend's two default sources once per sequence (the Intensity pose graph and
the frame-to-model TSDF tracker), then prints for each source and for their fusion at several sigma
scales of the second source (odometry.fusion.FusedTracking.fuse on the same two trajectories):
ATE RMSE (SE(3)-aligned) and the motion ratios over 20-frame windows against the reference
(mvss_geo.metrics.motion_ratios: how much the estimate turns and moves relative to it).

    OMP_NUM_THREADS=1 python benchmarks/study_fusion.py --sequences kitchen,kitchen-0-149 \
        --scales 1,1.25,1.5,1.75,2,2.5 --out runs/study_fusion.json

Sequences as in bench_odometry.py. Open3D runs single-threaded (reproducible).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_odometry as bench  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--sequences", default="kitchen")
    p.add_argument("--scales", default="1,1.5,2", help="sigma scales of the second source to fuse with")
    p.add_argument("--delta", type=int, default=20, help="window of the motion ratios (frames)")
    p.add_argument("--sources", default=None,
                   help='JSON list of [backend, options, scale] (default: the fusion backend\'s), e.g. '
                        '\'[["posegraph", {}, 1], ["model", {}, 1.5]]\'; the scan replaces the second scale')
    p.add_argument("--synth-dir", type=Path, default=bench.ROOT / "runs" / "odometry" / "synth_target")
    p.add_argument("--out", type=Path, default=None, help="JSON with every number printed")
    args = p.parse_args(argv)

    from mvss_geo.io_utils import atomic_write_json
    from mvss_geo.metrics import ate, motion_ratios
    from odometry.base import PoseSource
    from odometry.fusion import FusedTracking

    PoseSource.open3d_threads = 1
    fusion = FusedTracking(**({"sources": json.loads(args.sources)} if args.sources else {}))
    scales = [float(s) for s in args.scales.split(",")]
    rows = []
    for name in args.sequences.split(","):
        seq = bench.load_sequence(name, args.synth_dir, quick=False)
        gt = seq.gt_poses
        trajs = [src.track(seq) for src, _ in fusion.sources]

        def describe(label: str, T: np.ndarray, **extra) -> None:
            m = motion_ratios(gt, T, delta=args.delta)
            row = {"sequence": name, "label": label, "ate_rmse_m": ate(gt, T, align="se3").rmse,
                   "rotation_ratio": m.rotation, "translation_ratio": m.translation,
                   "rotation_axes_ratio": list(m.rotation_axes), **extra}
            rows.append(row)
            print(f"{name:16s} {label:28s} ATE {100 * row['ate_rmse_m']:5.2f} cm   turns x{m.rotation:.3f} "
                  f"(pitch {m.rotation_axes[0]:.3f}, yaw {m.rotation_axes[1]:.3f}, roll {m.rotation_axes[2]:.3f})"
                  f"   moves x{m.translation:.3f}", flush=True)

        for (src, _), tr in zip(fusion.sources, trajs):
            describe(src.name, tr.T_world_cam, unreliable=int((~tr.valid).sum()))
        for s in scales:
            T, _ = fusion.fuse([tr.T_world_cam for tr in trajs], [tr.valid for tr in trajs], [1.0, s])
            describe(f"fusion (second source x{s:g})", T, scale=s)
    if args.out:
        atomic_write_json(args.out, {"command": " ".join(sys.argv), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
