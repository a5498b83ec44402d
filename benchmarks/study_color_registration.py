"""How far apart are the colour and depth images of a sequence, and does registering them help odometry?

7-Scenes colour and depth come from the Kinect's two cameras and are not registered to each other
(shared/data README). This study, without any ground truth:

1. fits a colour-camera model to the depth camera by edge alignment: every depth discontinuity pixel
   is back-projected with the depth K, moved by a baseline (tx, ty) and projected with a colour focal
   length fc and principal-point shift (dcx, dcy); the score is the mean colour-gradient magnitude
   read at those places (Nelder-Mead from fc = 0.9 x the depth focal length, tx = -2 cm; fitted on
   `--fit-frames`, scored on the disjoint `--check-frames`);
2. then runs odometry backends on the raw frames and on frames whose colour is resampled into the depth
   camera with that model (`--fc` overrides the fitted focal length, e.g. to scan it), and prints ATE and
   the path-length ratio estimate / ground truth over 20-frame windows (< 1: the path comes out short).

    OMP_NUM_THREADS=1 python benchmarks/study_color_registration.py --sequence kitchen \
        --backends rgbd-320,posegraph --out runs/odometry/color_registration.json
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_odometry as bench  # noqa: E402


def _frames(spec: str, n: int) -> list[int]:
    start, stop, step = (int(x) for x in spec.split(":"))
    return list(range(start, min(stop, n), step))


def _depth_edges(depth: np.ndarray, rel_jump: float = 0.05) -> np.ndarray:
    """Pixels whose depth differs from the left or upper neighbour by more than rel_jump x depth."""
    z = np.where(depth > 0, depth, np.nan)
    with np.errstate(invalid="ignore"):
        jump = np.fmax(np.abs(z - np.roll(z, 1, 1)), np.abs(z - np.roll(z, 1, 0)))
        return (jump > rel_jump * z) & (depth > 0)


def color_coordinates(depth: np.ndarray, K: np.ndarray, params: np.ndarray, v=None, u=None):
    """Colour-image coordinates of depth pixels (all of them, or those at rows v / columns u)."""
    fc, tx, ty, dcx, dcy = params
    if v is None:
        v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    z = depth[v, u]
    z = np.where(z > 0, z, np.nanmedian(np.where(depth > 0, depth, np.nan)))  # no depth: the median plane
    x = (u - K[0, 2]) * z / K[0, 0] + tx
    y = (v - K[1, 2]) * z / K[1, 1] + ty
    return (fc * x / z + K[0, 2] + dcx).astype(np.float32), (fc * y / z + K[1, 2] + dcy).astype(np.float32)


def edge_score(frames, params: np.ndarray) -> float:
    """Mean colour-gradient magnitude at the mapped depth edges (higher: better aligned)."""
    scores = []
    for f in frames:
        grey = cv2.GaussianBlur(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (5, 5), 1.0)
        grad = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
        v, u = np.nonzero(_depth_edges(f.depth_m))
        uc, vc = color_coordinates(f.depth_m, f.K, params, v, u)
        ok = (uc >= 0) & (uc < grad.shape[1] - 1) & (vc >= 0) & (vc < grad.shape[0] - 1)
        scores.append(cv2.remap(grad, uc[ok][None], vc[ok][None], cv2.INTER_LINEAR).mean())
    return float(np.mean(scores))


def register_color(frame, params: np.ndarray):
    """The frame with its colour resampled at the depth pixels (bilinear)."""
    from mvss_geo.frame import RGBDFrame

    uc, vc = color_coordinates(frame.depth_m, frame.K, params)
    rgb = cv2.remap(frame.rgb, uc, vc, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return RGBDFrame(rgb=rgb, depth_m=frame.depth_m, K=frame.K, timestamp=frame.timestamp,
                     T_world_cam=frame.T_world_cam, name=frame.name)


def path_ratio(T_est: np.ndarray, T_gt: np.ndarray, k: int = 20) -> float:
    """sum of |translation over k frames| of the estimate / the same of the ground truth."""
    def lengths(T):
        return np.array([np.linalg.norm((np.linalg.inv(T[i]) @ T[i + k])[:3, 3]) for i in range(len(T) - k)])
    return float(lengths(T_est).sum() / lengths(T_gt).sum())


def main(argv=None) -> int:
    from scipy.optimize import minimize

    from mvss_geo.frame import InMemorySequence
    from mvss_geo.io_utils import atomic_write_json
    from mvss_geo.metrics import ate
    from odometry.registry import create

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequence", default="kitchen", help=f"one of {', '.join(bench.SEQUENCES)}")
    p.add_argument("--fit-frames", default="0:300:20", help="START:STOP:STEP of the frames the model is fitted on")
    p.add_argument("--check-frames", default="10:300:20", help="disjoint frames it is scored on")
    p.add_argument("--backends", default="rgbd-320,posegraph", help=f"labels from: {', '.join(bench.BACKENDS)}")
    p.add_argument("--fc", type=float, nargs="*", default=[], help="colour focal lengths to run besides the fitted one")
    p.add_argument("--out", default=None, help="JSON report")
    p.add_argument("--synth-dir", default=str(bench.ROOT / "runs" / "odometry" / "synth_target"))
    args = p.parse_args(argv)

    seq = bench.load_sequence(args.sequence, Path(args.synth_dir), False)
    fit = [seq[i] for i in _frames(args.fit_frames, len(seq))]
    check = [seq[i] for i in _frames(args.check_frames, len(seq))]
    f_depth = float(seq.K[0, 0])
    identity = np.array([f_depth, 0.0, 0.0, 0.0, 0.0])
    x0 = np.array([0.9 * f_depth, -0.02, 0.0, 0.0, 0.0])
    simplex = np.vstack([x0, x0 + np.diag([0.02 * f_depth, 0.01, 0.01, 4.0, 4.0])])
    res = minimize(lambda x: -edge_score(fit, x), x0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "maxiter": 200, "xatol": 0.05, "fatol": 0.01})
    fitted = res.x
    report = {"sequence": args.sequence, "fitted": {"fc": fitted[0], "tx_m": fitted[1], "ty_m": fitted[2],
                                                    "dcx": fitted[3], "dcy": fitted[4]},
              "edge_score_check": {"unregistered": edge_score(check, identity), "fitted": edge_score(check, fitted)},
              "runs": []}
    print(f"fitted colour model: fc {fitted[0]:.1f} px (depth {f_depth:.1f}), baseline ({fitted[1] * 100:.2f}, "
          f"{fitted[2] * 100:.2f}) cm, principal shift ({fitted[3]:.1f}, {fitted[4]:.1f}) px")
    print(f"edge score on the check frames: unregistered {report['edge_score_check']['unregistered']:.1f}, "
          f"fitted {report['edge_score_check']['fitted']:.1f}")
    variants = [("raw", None), (f"registered fc {fitted[0]:.0f}", fitted)]
    variants += [(f"registered fc {fc:.0f}", np.r_[fc, fitted[1:]]) for fc in args.fc]
    gt = seq.gt_poses
    for name, params in variants:
        s = seq if params is None else InMemorySequence(frames=[register_color(f, params) for f in seq.frames],
                                                        name=f"{args.sequence}-registered")
        for label in [b.strip() for b in args.backends.split(",") if b.strip()]:
            backend, options = bench.BACKENDS[label]
            T = create(backend, **options).track(s).T_world_cam
            row = {"colour": name, "backend": label, "ate_rmse_m": ate(gt, T, align="se3").rmse,
                   "path_ratio_20": path_ratio(T, gt)}
            report["runs"].append(row)
            print(f"{name:22s} {label:12s} ATE {row['ate_rmse_m'] * 100:5.2f} cm   path ratio (20 frames) "
                  f"{row['path_ratio_20']:.3f}", flush=True)
    if args.out:
        report["command"] = "python benchmarks/study_color_registration.py " + " ".join(
            argv if argv is not None else sys.argv[1:])
        report["omp_num_threads"] = os.environ.get("OMP_NUM_THREADS")
        atomic_write_json(Path(args.out), report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
