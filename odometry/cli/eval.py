"""`odometry eval GT EST`: ATE (and RPE) of a TUM trajectory against a reference, as evo_ape/evo_rpe."""
from __future__ import annotations

import argparse

from mvss_geo.command_line import positive_float, positive_int

OUTPUTS = {"plot": "file", "json": "file"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("gt", help="reference trajectory (TUM format)")
    p.add_argument("est", help="estimated trajectory (TUM format)")
    p.add_argument("--align", choices=("se3", "sim3", "none"), default="se3",
                   help="Umeyama alignment of the estimate (evo -a = se3, -as = sim3)")
    p.add_argument("--max-diff", type=positive_float, default=0.01, help="max timestamp difference for association (s)")
    p.add_argument("--delta", type=positive_int, default=1, help="RPE frame delta")
    p.add_argument("--plot", metavar="PNG", help="write a top view of reference and aligned estimate")
    p.add_argument("--json", metavar="FILE", help="write all numbers as JSON")


def evaluate(gt: str, est: str, align: str = "se3", max_diff: float = 0.01, delta: int = 1) -> dict:
    """ATE and RPE of two TUM files as a JSON-ready dict (plus the ATE result under '_ate').

    Both files are put in time order (with a warning); a timestamp repeated in the estimate is
    an error naming its lines, one repeated in the reference keeps its first line (with a warning:
    published ground truth has such lines, e.g. TUM fr2/desk).
    """
    from mvss_geo.metrics import ate, rpe
    from mvss_geo.trajectory_io import read_tum

    ref, traj = read_tum(gt, repeats="first"), read_tum(est)
    a = ate(ref, traj, align=align, max_diff=max_diff)
    r = rpe(ref, traj, delta=delta, align="sim3" if align == "sim3" else "none", max_diff=max_diff)
    return {
        "reference": str(gt), "estimate": str(est), "align": align, "max_diff_s": max_diff,
        "matched_poses": a.stats.n, "scale": a.scale,
        "ate_m": a.stats.as_dict(),
        "rpe": {"delta_frames": delta, "trans_m": r.trans.as_dict(), "rot_deg": r.rot_deg.as_dict()},
        "_ate": a,
    }


def run(args: argparse.Namespace) -> int:
    from mvss_geo.io_utils import atomic_write_json

    res = evaluate(args.gt, args.est, args.align, args.max_diff, args.delta)
    a = res.pop("_ate")
    s = res["ate_m"]
    print(f"matched poses: {res['matched_poses']}  align: {args.align}"
          + (f"  scale: {res['scale']:.6f}" if args.align == "sim3" else ""))
    print(f"ATE (m)  rmse {s['rmse']:.6f}  mean {s['mean']:.6f}  median {s['median']:.6f}  "
          f"max {s['max']:.6f}  std {s['std']:.6f}")
    rt, rr = res["rpe"]["trans_m"], res["rpe"]["rot_deg"]
    print(f"RPE (delta {args.delta} frames)  trans rmse {rt['rmse']:.6f} m  mean {rt['mean']:.6f} m  |  "
          f"rot rmse {rr['rmse']:.4f} deg  mean {rr['mean']:.4f} deg")
    if args.plot:
        from mvss_geo.plots import plot_trajectories

        plot_trajectories(args.plot, a.positions_ref, [a.positions_est_aligned], labels=["estimate (aligned)"],
                          errors=a.errors, title=f"ATE rmse {s['rmse'] * 100:.2f} cm ({args.align})")
        print(f"plot: {args.plot}")
    if args.json:
        atomic_write_json(args.json, res)
        print(f"json: {args.json}")
    return 0
