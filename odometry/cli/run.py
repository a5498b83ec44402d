"""`odometry run SEQUENCE --backend NAME --out traj.txt`: track a sequence, write a TUM trajectory."""
from __future__ import annotations

import argparse


def add_range_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequence", help="RGB-D sequence folder (any layout open_sequence reads)")
    p.add_argument("--start", type=int, default=0, help="first frame (position in the sequence)")
    p.add_argument("--end", type=int, default=None, help="stop before this frame")
    p.add_argument("--stride", type=int, default=1, help="take every n-th frame")
    p.add_argument("--layout", default="auto", help="reader layout (auto-detected by default)")
    p.add_argument("--open3d-threads", type=int, default=0, metavar="N",
                   help="threads Open3D may use: 0 = all cores (real time; Open3D's parallel sums make runs "
                        "differ slightly); 1 = bit-reproducible trajectories, ~1.5x slower on 2 cores")


def apply_open3d_threads(args: argparse.Namespace) -> None:
    """Set every backend's Open3D thread limit (odometry.base.PoseSource.open3d_threads) for this process."""
    from odometry.base import PoseSource

    PoseSource.open3d_threads = int(args.open3d_threads)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_range_arguments(p)
    p.add_argument("--backend", default="posegraph", help="pose source (see `odometry backends`)")
    p.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE",
                   help="backend option, JSON values (e.g. -o method=Intensity -o downsample=2)")
    p.add_argument("--out", required=True, help="output trajectory, TUM format (evo-compatible)")
    p.add_argument("--report", help="write a JSON report (timing, unreliable frames, ATE/RPE if GT exists)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from mvss_geo.io_utils import atomic_write_json
    from odometry.pipeline import evaluate_against_gt, open_range, parse_options, report, run_backend, write_trajectory

    apply_open3d_threads(args)
    seq = open_range(args.sequence, args.start, args.end, args.stride, args.layout)
    options = parse_options(args.option)
    traj = run_backend(seq, args.backend, options, progress=not args.no_progress)
    path, dropped = write_trajectory(args.out, traj, header=f"odometry run {args.sequence} --backend {args.backend}")
    ev = evaluate_against_gt(traj, seq)
    rep = report(traj, args.backend, options, seq, ev, dropped)
    print(f"{args.backend}: {len(traj)} frames, median {rep['ms_per_frame']['median']:.1f} ms/frame -> {path}")
    if traj.unreliable:
        print(f"{len(traj.unreliable)} unreliable frame(s):")
        for i, r in traj.unreliable[:20]:
            print(f"  {i} {traj.frame_names[i] if i < len(traj.frame_names) else ''}: {r}")
        if len(traj.unreliable) > 20:
            print(f"  ... {len(traj.unreliable) - 20} more in the report")
    if ev:
        print(f"ATE rmse {ev['ate_m']['rmse'] * 100:.2f} cm (max {ev['ate_m']['max'] * 100:.2f} cm), "
              f"RPE {ev['rpe']['trans_m']['rmse'] * 1000:.2f} mm/frame vs the sequence ground truth")
    if args.report:
        atomic_write_json(args.report, rep)
        print(f"report: {args.report}")
    return 0
