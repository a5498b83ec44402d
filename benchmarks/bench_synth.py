"""Speed of the synthetic generator: median ms/frame for render, and for render + write (GraspNet layout).

    OMP_NUM_THREADS=1 python benchmarks/bench_synth.py --frames 24 --domain both
    OMP_NUM_THREADS=1 python benchmarks/bench_synth.py --frames 24 --domain clutter-target --seed S   # the ratio

Ray casting and OpenCV run with one thread (--cv-threads). Both wall-clock and process CPU
time are reported, with the load average: on a shared machine the CPU time is the steadier of
the two. PNG level 1 is the writer's default (mvss_geo/synth/png.py for noisy colour and depth).
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def reference_kernel_ms(repeats: int = 20) -> float:
    """CPU ms of a fixed numpy workload (40 float32 passes over 640x480): compares machines and loads."""
    a = np.random.default_rng(0).random(640 * 480, dtype=np.float32)
    b = np.empty_like(a)
    times = []
    for _ in range(repeats):
        c = time.process_time()
        for _ in range(20):
            np.multiply(a, 1.0001, out=b)
            np.add(b, a, out=b)
        times.append(time.process_time() - c)
    return statistics.median(times) * 1e3


def bench(domain: str, frames: int, width: int, height: int, png_level: int, seed: int) -> dict:
    from mvss_geo.datasets.graspnet_writer import write_frame
    from mvss_geo.synth import SceneRenderer, SynthConfig, camera_path, frame_rng, sample_scene

    cfg = SynthConfig.for_domain(domain)
    (renderer, w_init, c_init) = _timed(lambda: SceneRenderer(sample_scene(cfg, seed), cfg, width, height))
    poses = camera_path(cfg, seed, frames)
    renderer.render(poses[0], frame_rng(seed, 0))  # warm-up
    render_w, render_c, total_w, total_c = [], [], [], []
    for i, T in enumerate(poses):
        _, w, c = _timed(lambda: renderer.render(T, frame_rng(seed, i)))
        render_w.append(w)
        render_c.append(c)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "kinect"
        for i, T in enumerate(poses):
            _, w, c = _timed(lambda: write_frame(folder, i, renderer.render(T, frame_rng(seed, i)), png_level))
            total_w.append(w)
            total_c.append(c)
        size_mb = sum(p.stat().st_size for p in folder.rglob("*.png")) / frames / 1e6
    med = statistics.median
    return {"domain": domain, "init_s": w_init, "render_wall": med(render_w) * 1e3, "render_cpu": med(render_c) * 1e3,
            "total_wall": med(total_w) * 1e3, "total_cpu": med(total_c) * 1e3, "mb_per_frame": size_mb}


def geometry_agreement(size: tuple[int, int], scenes: int = 3, frames: int = 16) -> None:
    """Share of co-visible pixels whose labels, warped by the true pose and depth, match the other view."""
    from mvss_geo.geometry import relative_pose, reproject, warp_labels
    from mvss_geo.synth import SynthConfig, render_scene

    cfg = SynthConfig.for_domain("target")
    pairs = [(0, 1), (0, 4), (3, 11), (15, 5)]
    for clean, tol in ((True, (0.005, 0.005)), (False, (0.005, 0.005)), (False, (0.02, 0.03))):
        vals = []
        for seed in range(scenes):
            fr = render_scene(cfg, seed, frames=frames, size=size, clean_depth=clean)
            for i, j in pairs:
                a, b = fr[i], fr[j]
                rep = reproject(a.depth_m, a.K, relative_pose(a.T_world_cam, b.T_world_cam), b.K,
                                b.depth_m.shape, depth_t=b.depth_m, abs_tol_m=tol[0], rel_tol=tol[1])
                w = warp_labels(a.labels, rep, b.depth_m.shape)
                m = (w >= 0) & (b.depth_m > 0)
                vals.append(float((w[m] == b.labels[m]).mean()))
        print(f"{size[0]}x{size[1]} {'clean' if clean else 'sensor'} depth, tolerance {tol[0] * 1000:.0f} mm + "
              f"{tol[1] * 100:.1f} %: label agreement min {min(vals):.4f} mean {np.mean(vals):.4f} "
              f"({scenes} scenes x {len(pairs)} pairs of a {frames}-frame arc)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--domain", choices=("target", "pretrain", "clutter", "both", "clutter-target"), default="both",
                   help="both: target and pretrain; clutter-target: clutter and target alternating twice, "
                        "with the per-frame CPU ratio")
    p.add_argument("--png-level", type=int, default=1)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--geometry", action="store_true", help="also report the multi-view label agreement")
    p.add_argument("--cv-threads", type=int, default=1,
                   help="OpenCV worker threads (cv2.setNumThreads; 1: everything on one core, as write_dataset runs)")
    args = p.parse_args()
    import cv2
    cv2.setNumThreads(args.cv_threads)
    load0 = os.getloadavg()[0]
    domains = {"both": ["target", "pretrain"], "clutter-target": ["clutter", "target", "clutter", "target"]}.get(
        args.domain, [args.domain])
    print(f"{args.width}x{args.height}, {args.frames} frames, PNG level {args.png_level}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, OpenCV threads {cv2.getNumThreads()}, "
          f"{os.cpu_count()} CPUs, "
          f"load average {load0:.1f} at start; reference kernel {reference_kernel_ms():.2f} ms cpu")
    print(f"{'domain':9s} {'init s':>7s} {'render ms (cpu)':>16s} {'render+write ms (cpu)':>22s} "
          f"{'fps wall (cpu)':>15s} {'MB/frame':>9s}")
    results: dict[str, list[dict]] = {}
    for d in domains:
        r = bench(d, args.frames, args.width, args.height, args.png_level, args.seed)
        results.setdefault(d, []).append(r)
        print(f"{d:9s} {r['init_s']:7.2f} {r['render_wall']:7.1f} ({r['render_cpu']:5.1f}) "
              f"{r['total_wall']:12.1f} ({r['total_cpu']:5.1f}) "
              f"{1e3 / r['total_wall']:7.1f} ({1e3 / r['total_cpu']:5.1f}) {r['mb_per_frame']:9.2f}")
    if "clutter" in results and "target" in results:
        def cpu(d: str, key: str) -> float:
            return statistics.median(r[key] for r in results[d])
        print(f"clutter / target CPU per frame (median of the runs): "
              f"render {cpu('clutter', 'render_cpu') / cpu('target', 'render_cpu'):.2f}, "
              f"render + write {cpu('clutter', 'total_cpu') / cpu('target', 'total_cpu'):.2f}; "
              f"scene set-up {cpu('clutter', 'init_s'):.2f} s vs {cpu('target', 'init_s'):.2f} s (wall)")
    print(f"load average {os.getloadavg()[0]:.1f} at end (median over frames; wall includes waiting for the CPU)")
    if args.geometry:
        for size in ((64, 48), (args.width, args.height)):
            geometry_agreement(size)


if __name__ == "__main__":
    main()
