"""Median time of mvss_geo.geometry.reproject (and warp_labels) at 640x480 on one core.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_geometry.py [--repeat 30]
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mvss_geo.geometry import reproject, se3, warp_labels  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402


def scene(h: int = 480, w: int = 640) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A plane at 1.5 m with a box in front, seen from two poses 5 cm / 3 deg apart."""
    K = np.array([[585.0, 0, w / 2], [0, 585.0, h / 2], [0, 0, 1]])
    depth = np.full((h, w), 1.5, np.float32)
    depth[150:330, 220:420] = 1.0
    depth[::7, ::11] = 0.0  # some holes
    T = se3(Rotation.from_euler("xyz", [1, 3, 0.5], degrees=True).as_matrix(), [0.05, 0.01, 0.0])
    labels = (depth < 1.2).astype(np.int32)
    return depth, K, T, labels


def reproject_baseline(depth_r, K_r, T_t_r, K_t, target_shape, depth_t=None, abs_tol_m=0.02, rel_tol=0.03):
    """The skeleton's first reproject (back-project to XYZ, matrix product, full-image z-buffer):
    the baseline the current one is timed against in the same run."""
    from mvss_geo.geometry import backproject, project

    h_t, w_t = target_shape
    xyz_r = backproject(depth_r, K_r)
    p_t = xyz_r @ T_t_r[:3, :3].T.astype(np.float32) + T_t_r[:3, 3].astype(np.float32)
    u, v, z = project(p_t, K_t)
    with np.errstate(invalid="ignore"):
        ui = np.floor(u + 0.5)
        vi = np.floor(v + 0.5)
        valid = (depth_r > 0) & (z > 1e-6) & (ui >= 0) & (ui < w_t) & (vi >= 0) & (vi < h_t)
    ui = np.where(valid, ui, 0).astype(np.int32)
    vi = np.where(valid, vi, 0).astype(np.int32)
    tol = abs_tol_m + rel_tol * z
    flat = vi * w_t + ui
    zbuf = np.full(h_t * w_t, np.inf, dtype=np.float32)
    np.minimum.at(zbuf, flat[valid], z[valid].astype(np.float32))
    with np.errstate(invalid="ignore"):
        valid &= z <= zbuf[flat] + tol
        if depth_t is not None:
            d_t = depth_t[vi, ui]
            valid &= (d_t > 0) & (np.abs(z - d_t) <= tol)
    return valid


def median_time(fn, repeat: int, clock=time.process_time) -> float:
    """Median seconds of fn() over `repeat` runs. The default clock is this process's CPU time, which
    a machine shared with other jobs inflates much less than wall time (use --wall for wall time)."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--wall", action="store_true", help="time with the wall clock instead of CPU time")
    args = ap.parse_args()
    clock = time.perf_counter if args.wall else time.process_time
    kind = "wall" if args.wall else "CPU"
    depth, K, T, labels = scene()
    t_rep = median_time(lambda: reproject(depth, K, T, K, depth.shape, depth_t=depth), args.repeat, clock)
    t_base = median_time(lambda: reproject_baseline(depth, K, T, K, depth.shape, depth_t=depth), args.repeat, clock)
    rep = reproject(depth, K, T, K, depth.shape, depth_t=depth)
    same = np.mean(rep.valid == reproject_baseline(depth, K, T, K, depth.shape, depth_t=depth))
    t_warp = median_time(lambda: warp_labels(labels, rep, depth.shape), args.repeat, clock)
    print(f"reproject 640x480 (with target depth): median {t_rep * 1e3:.1f} ms {kind} time over {args.repeat} runs")
    print(f"baseline (skeleton) reproject: median {t_base * 1e3:.1f} ms; speed-up {t_base / t_rep:.2f}x; "
          f"same valid mask on {same * 100:.3f} % of pixels")
    print(f"warp_labels 640x480: median {t_warp * 1e3:.1f} ms; valid pixels {rep.valid.mean():.3f}")


if __name__ == "__main__":
    main()
