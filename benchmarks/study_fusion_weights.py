"""How the `fusion` backend's ATE depends on the relative weight of its sources, and whether the weight
can be estimated from the trajectories themselves instead of chosen on a sequence.

Each source of `fusion` (its DEFAULT_SOURCES) tracks every sequence once (trajectories cached in
--cache); the cached trajectories are then fused with the second source's sigma scale set to each of
--scales, and to the scale estimated from the data ("est"):

  per source s, frame-to-frame motions xi_s,i (rotation vector, translation) over the frames all
  sources mark reliable; with independent white noise of variance v_s on each motion and a true
  change of motion A shared by all sources,
    mean |xi_a,i - xi_b,i|^2        = v_a + v_b          (the sources' disagreement: the motion cancels)
    mean |xi_s,i+1 - xi_s,i|^2 / 2  = v_s + A / 2        (each source's own jitter)
  solved for v_s >= 0 by least squares (rotation and translation apart), robustly (median-based means);
  the estimated scale of source b is sqrt(v_b / v_a), the geometric mean of its rotation and
  translation ratios.

    OMP_NUM_THREADS=1 python benchmarks/study_fusion_weights.py --sequences all \
        --open3d-threads 1 --cache runs/fusion_weights --out runs/fusion_weights/all.json
    python benchmarks/study_fusion_weights.py --summary runs/fusion_weights/a.json runs/fusion_weights/b.json

"hat": the scale from each trajectory's own ATE estimated without the reference, by the N-cornered hat
of bench_odometry (`own_errors`) over the two sources and the --hat trajectories.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from mvss_geo.geometry import relative_pose

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_odometry import ROOT, agreement, expand, load_sequence, own_errors, run_one  # noqa: E402

#: an own-error estimate below this (m) is taken as this when it divides
HAT_FLOOR_M = 0.001


def motions(T: np.ndarray) -> np.ndarray:
    """N x 4 x 4 camera-to-world -> (N-1) x 6 frame-to-frame motions (rotation vector, translation)."""
    rel = relative_pose(T[1:], T[:-1])       # frame i+1 in frame i
    return np.concatenate([Rotation.from_matrix(rel[:, :3, :3]).as_rotvec(), rel[:, :3, 3]], axis=1)


def robust_mean_square(x: np.ndarray) -> float:
    """Mean squared norm of the rows of x, from their median (chi-square with x.shape[1] dof)."""
    if len(x) == 0:
        return float("nan")
    return float(np.median((x ** 2).sum(1)) / chi2.median(x.shape[1]) * x.shape[1])


def estimated_variances(poses: list[np.ndarray], valid: list[np.ndarray]) -> np.ndarray:
    """S x 2 per-motion noise variances (rotation rad^2, translation m^2) of S >= 2 sources (see the docstring)."""
    ok = np.logical_and.reduce([np.asarray(v, bool) for v in valid])
    step_ok = ok[:-1] & ok[1:]
    xi = [motions(np.asarray(P, np.float64)) for P in poses]
    S = len(poses)
    out = np.zeros((S, 2))
    for g, sl in enumerate((slice(0, 3), slice(3, 6))):
        rows, rhs = [], []
        for a in range(S):
            for b in range(a + 1, S):
                d = (xi[a] - xi[b])[step_ok][:, sl]
                r = np.zeros(S + 1)
                r[a] = r[b] = 1.0
                rows.append(r), rhs.append(robust_mean_square(d))
        jerk_ok = step_ok[:-1] & step_ok[1:]
        for s in range(S):
            j = (xi[s][1:] - xi[s][:-1])[jerk_ok][:, sl]
            r = np.zeros(S + 1)
            r[s], r[S] = 1.0, 0.5
            rows.append(r), rhs.append(0.5 * robust_mean_square(j))
        sol, _ = nnls(np.array(rows), np.array(rhs))
        out[:, g] = sol[:S]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", default="real", help="bench_odometry sequence names or presets")
    p.add_argument("--scales", default="0.5,0.75,1,1.5,2,3", help="sigma scales of the second source to fuse with")
    p.add_argument("--cache", default=str(ROOT / "runs" / "fusion_weights"), help="where tracked trajectories go")
    p.add_argument("--synth-dir", default=str(ROOT / "runs" / "odometry" / "synth_target"))
    p.add_argument("--open3d-threads", type=int, default=0)
    p.add_argument("--hat", default="baseline,kiss",
                   help="further trajectories (bench_odometry labels) for the N-cornered-hat estimate")
    p.add_argument("--out", help="JSON of every number")
    p.add_argument("--summary", nargs="+", metavar="JSON", help="print one table of earlier --out files and stop")
    args = p.parse_args(argv)
    if args.summary:
        rows = [r for f in args.summary for r in json.loads(Path(f).read_text())]
        print_table(rows, [k for k in rows[0] if k[0].isdigit()] + ["est", "hat"])
        return 0
    from mvss_geo.metrics import ate
    from odometry.base import PoseSource

    PoseSource.open3d_threads = args.open3d_threads
    from odometry.fusion import DEFAULT_SOURCES, FusedTracking

    fusion = FusedTracking()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    scales = [float(s) for s in args.scales.split(",")]
    hat_set = [b for b in args.hat.split(",") if b]
    rows = []
    for name in expand(args.sequences):
        seq = load_sequence(name, Path(args.synth_dir))
        poses, valid = [], []
        for k, (src, _) in enumerate(fusion.sources):
            f = cache / f"{name}_source{k}.npz"
            if not f.exists():
                traj = src.track(seq)
                np.savez(f, T=traj.T_world_cam, valid=np.asarray(traj.valid, bool))
            z = np.load(f)
            poses.append(z["T"]), valid.append(z["valid"])
        others = {}
        for label in ["baseline"] + [b for b in hat_set if b != "baseline"]:
            f = cache / f"{name}_{label}.npz"
            if not f.exists():
                r = run_one(seq, label, keep_trajectory=True)
                np.savez(f, T=r["T_world_cam"], ate_rmse_m=r["ate_rmse_m"])
            others[label] = np.load(f)
        base = float(others["baseline"]["ate_rmse_m"])
        var = estimated_variances(poses, valid)
        ratio = np.sqrt(var[1] / np.maximum(var[0], 1e-18))
        est = float(np.sqrt(ratio[0] * ratio[1]))
        own = own_errors(agreement({"source0": poses[0], "source1": poses[1],
                                    **{k: v["T"] for k, v in others.items() if k in hat_set}}))
        hat = float(np.clip(own.get("source1", 1.0) / max(own.get("source0", 1.0), HAT_FLOOR_M), 0.1, 10.0))
        row = {"sequence": name, "baseline_cm": 100 * base, "est_scale": est, "hat_scale": hat,
               "own_cm": {k: 100 * v for k, v in own.items()},
               "est_ratio_rot": float(ratio[0]), "est_ratio_trans": float(ratio[1]),
               "sources_cm": [100 * ate(seq.gt_poses, P, align="se3").rmse for P in poses]}
        for label, s in [(f"{x:g}", x) for x in scales] + [("est", est), ("hat", hat)]:
            T, _ = fusion.fuse(poses, valid, [DEFAULT_SOURCES[0][2], s])
            row[label] = 100 * ate(seq.gt_poses, T, align="se3").rmse
        rows.append(row)
        print(f"{name}: baseline {row['baseline_cm']:.2f} cm, sources "
              + " / ".join(f"{c:.2f}" for c in row["sources_cm"])
              + f", est scale {est:.2f} (rot {ratio[0]:.2f}, trans {ratio[1]:.2f}), hat scale {hat:.2f} (own "
              + ", ".join(f"{k} {100 * v:.2f}" for k, v in own.items()) + "); fused "
              + ", ".join(f"{lab} {row[lab]:.2f}" for lab in [f"{x:g}" for x in scales] + ["est", "hat"]), flush=True)
    print_table(rows, [f"{x:g}" for x in scales] + ["est", "hat"])
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


def print_table(rows: list[dict], labels: list[str]) -> None:
    """Fused ATE cm (ratio to the baseline) per scale and sequence, with the worst and mean ratio."""
    print("\n| scale | " + " | ".join(r["sequence"] for r in rows) + " | worst / base | mean / base |")
    print("|---|" + "---|" * (len(rows) + 2))
    for lab in labels:
        ratios = [r[lab] / r["baseline_cm"] for r in rows]
        print(f"| {lab} | " + " | ".join(f"{r[lab]:.2f} ({r[lab] / r['baseline_cm']:.2f})" for r in rows)
              + f" | {max(ratios):.2f} | {np.mean(ratios):.2f} |")


if __name__ == "__main__":
    raise SystemExit(main())
