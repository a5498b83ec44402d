"""Benchmark of the geometric pose backends.

Per sequence and backend: ATE RMSE / max (SE(3)-aligned, against the sequence's
ground truth), RPE per frame, median ms/frame, and the ratios against the plain
Open3D tensor frame-to-frame Hybrid odometry (default criteria, identity init)
measured in the same run. Frames are loaded into memory first, so the timings
are the backends' own (no disk reads).

    python benchmarks/bench_odometry.py                       # everything (long)
    python benchmarks/bench_odometry.py --sequences kitchen-0-149 --backends baseline,posegraph
    python benchmarks/bench_odometry.py --quick               # 60 kitchen frames, a smoke run

Sequences: kitchen (7-Scenes redkitchen 0-299), kitchen-0-149 (the tuning part),
kitchen-150-299, tote (50 frames, estimated reference poses), synth / synth1 (a 256-frame
synthetic `target` scene of mvss_geo.synth, seed 0 / 1, written once to --synth-dir
(seed 1: --synth-dir + "_seed1")).

ms/frame: median and mean of the backend's per-frame times (posegraph's keyframes and its
final Levenberg-Marquardt make the mean the honest throughput); fps = 1000 / mean;
time/base = mean / the baseline's mean.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MVSS_SHARED_DATA", ROOT.parent / "shared" / "data"))

#: the Intensity-only front end of `posegraph-intensity` (and of fusion's default first source)
INTENSITY_FRONTEND = {"downsample": 2, "source_stride": 2, "method": "Intensity"}

#: label -> (backend, options)
BACKENDS = {
    # plain Open3D: its own rgbd_odometry_multi_scale (nearest-pixel target lookup), default criteria
    "baseline": ("rgbd", {"engine": "open3d", "criteria_iterations": [10, 5, 3], "constant_velocity": False,
                          "information": False}),
    "rgbd": ("rgbd", {}),
    # the consecutive-edge front end of `posegraph` (its DEFAULT_FRONTEND), run on its own
    "rgbd-320": ("rgbd", {"downsample": 2, "source_stride": 2}),
    "rgbd-320-o3d": ("rgbd", {"downsample": 2, "engine": "open3d", "criteria_iterations": [20, 10, 5]}),
    "rgbd-intensity": ("rgbd", {"method": "Intensity"}),
    "icp": ("icp", {}),
    "icp-local": ("icp", {"local_model": True}),
    "kiss": ("kiss", {}),
    "model": ("model", {}),
    "model-320": ("model", {"downsample": 2}),
    # Open3D's raycast as is (no half-voxel compensation): the earlier `model`
    "model-o3d": ("model", {"raycast_offset_voxels": 0.0}),
    "posegraph": ("posegraph", {}),
    "posegraph-kiss": ("posegraph", {"anchor": "kiss", "anchor_options": {"pixel_stride": 2}}),
    "posegraph-640": ("posegraph", {"frontend_options": {"downsample": 1}}),
    "posegraph-loop": ("posegraph", {"loop_closure": True}),
    "posegraph-kf3": ("posegraph", {"keyframe_every": 3}),
    # Intensity registrations for consecutive and keyframe edges: depth warps the image, no depth residual
    "posegraph-intensity": ("posegraph", {"frontend_options": INTENSITY_FRONTEND}),
    # late fusion (odometry/fusion.py): the Intensity graph + frame-to-model at 320x240, 1.5x the sigmas (its defaults)
    "fusion": ("fusion", {}),
    # the same with frame-to-model at 640x480
    "fusion-model640": ("fusion", {"sources": [["posegraph", {"frontend_options": INTENSITY_FRONTEND}, 1.0], ["model", {}, 1.5]]}),
    # the default (Hybrid) graph as the photometric source
    "fusion-hybrid": ("fusion", {"sources": [["posegraph", {}, 1.0], ["model", {"downsample": 2}, 1.5]]}),
    "posegraph-intensity-kf3": ("posegraph", {"keyframe_every": 3, "frontend_options": INTENSITY_FRONTEND}),
    "posegraph-kf4": ("posegraph", {"keyframe_every": 4}),
    "posegraph-kf5": ("posegraph", {"keyframe_every": 5}),
    # faster keyframe edges (5 iterations per level, x2 target): ~24 instead of ~20 fps
    "posegraph-fastkf": ("posegraph", {"keyframe_frontend_options": {"downsample": 1, "source_stride": [1, 1, 2],
                                                                     "target_upsample": [1, 2, 2],
                                                                     "criteria_iterations": [5, 5, 5]}}),
}
DEFAULT_BACKENDS = "baseline,rgbd,rgbd-320,icp,icp-local,kiss,model,posegraph"
SEQUENCES = ("kitchen", "kitchen-0-149", "kitchen-150-299", "tote", "synth", "synth1")


def load_sequence(name: str, synth_dir: Path, quick: bool):
    """An InMemorySequence of the named benchmark sequence (frames decoded up front)."""
    from mvss_geo.datasets import SubsetSequence, open_sequence
    from mvss_geo.frame import InMemorySequence

    if name.startswith("kitchen"):
        seq = open_sequence(SHARED / "7scenes-redkitchen")
        lo, hi = (0, 300) if name == "kitchen" else map(int, name.split("-")[1:])
        if quick:
            hi = min(hi, lo + 60)
        seq = SubsetSequence(seq, range(lo, hi))
    elif name == "tote":
        seq = open_sequence(SHARED / "tote-sample")
    elif name in ("synth", "synth1"):
        seed = 0 if name == "synth" else 1
        if seed:
            synth_dir = synth_dir.with_name(synth_dir.name + f"_seed{seed}")
        if not any(synth_dir.glob("scenes/scene_*/*/COMPLETE")):
            from mvss_geo.datasets.graspnet_writer import write_dataset
            from mvss_geo.synth import SynthConfig

            print(f"rendering the synthetic target scene (seed {seed}) into {synth_dir} (once) ...", flush=True)
            write_dataset(synth_dir, SynthConfig.for_domain("target"), scenes=1, frames=256, seed=seed, split="all")
        scene = sorted(synth_dir.glob("scenes/scene_*"))[0]
        cams = [c for c in sorted(scene.iterdir()) if (c / "rgb").is_dir()]
        seq = open_sequence(cams[0])
        if quick:
            seq = SubsetSequence(seq, range(0, 60))
    else:
        raise SystemExit(f"unknown sequence {name!r}; choose from {', '.join(SEQUENCES)}")
    frames = [seq[i] for i in range(len(seq))]
    return InMemorySequence(frames=frames, name=name)


def run_one(seq, label: str) -> dict:
    from mvss_geo.metrics import ate, rpe
    from odometry.registry import create

    backend, options = BACKENDS[label]
    src = create(backend, **options)
    t0 = time.perf_counter()
    traj = src.track(seq)
    wall = time.perf_counter() - t0
    gt = seq.gt_poses
    from mvss_geo.errors import TrajectoryError

    nan = float("nan")
    try:
        a = ate(gt, traj.T_world_cam, align="se3")
        r = rpe(gt, traj.T_world_cam, delta=1)
        err = (a.rmse, a.stats.max, r.trans.rmse, r.rot_deg.rmse)
    except TrajectoryError as exc:  # e.g. every frame lost: nothing to align
        err = (nan, nan, nan, nan)
        print(f"   {label}: {exc}", flush=True)
    ms = np.asarray(traj.ms_per_frame)
    row = {"label": label, "backend": backend, "options": options, "frames": len(traj),
           "ate_rmse_m": err[0], "ate_max_m": err[1], "rpe_trans_rmse_m": err[2],
           "rpe_rot_rmse_deg": err[3], "ms_median": float(np.median(ms)), "ms_mean": float(ms.mean()),
           "wall_s": wall, "unreliable": len(traj.unreliable),
           "unreliable_frames": [(int(i), why) for i, why in traj.unreliable][:20]}
    edges = getattr(src, "edges", None)
    if edges:
        row["edges"] = {k: sum(1 for e in edges if e[2] == k) for k in ("seq", "key", "loop", "weak", "anchor")}
    return row


def table(rows: list[dict], markdown: bool = False) -> str:
    head = ["sequence", "backend", "ATE rmse cm", "ATE max cm", "RPE mm", "RPE deg", "ms median", "ms mean",
            "fps", "ATE/base", "time/base", "unrel."]
    out = []
    for r in rows:
        out.append([r["sequence"], r["label"], f"{r['ate_rmse_m'] * 100:.2f}", f"{r['ate_max_m'] * 100:.2f}",
                    f"{r['rpe_trans_rmse_m'] * 1000:.2f}", f"{r['rpe_rot_rmse_deg']:.3f}", f"{r['ms_median']:.1f}",
                    f"{r['ms_mean']:.1f}", f"{1000 / r['ms_mean']:.1f}", f"{r.get('ate_ratio', float('nan')):.2f}",
                    f"{r.get('time_ratio', float('nan')):.2f}", str(r["unreliable"])])
    if markdown:
        return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                         + ["| " + " | ".join(c) + " |" for c in out])
    w = [max(len(h), *(len(c[k]) for c in out)) for k, h in enumerate(head)]
    line = lambda c: "  ".join(x.rjust(w[k]) if k > 1 else x.ljust(w[k]) for k, x in enumerate(c))  # noqa: E731
    return "\n".join([line(head)] + [line(c) for c in out])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", default="kitchen,kitchen-0-149,kitchen-150-299,tote,synth")
    p.add_argument("--backends", default=DEFAULT_BACKENDS, help=f"labels from: {', '.join(BACKENDS)}")
    p.add_argument("--out", default=str(ROOT / "runs" / "odometry" / "bench.json"))
    p.add_argument("--synth-dir", default=str(ROOT / "runs" / "odometry" / "synth_target"))
    p.add_argument("--quick", action="store_true", help="60 frames per sequence")
    p.add_argument("--open3d-threads", type=int, default=0,
                   help="Open3D thread limit of every backend (0: all cores, the backends' default; 1: reproducible)")
    args = p.parse_args(argv)
    from odometry.base import PoseSource

    PoseSource.open3d_threads = args.open3d_threads
    labels = [b.strip() for b in args.backends.split(",") if b.strip()]
    if "baseline" not in labels:
        labels.insert(0, "baseline")
    unknown = [b for b in labels if b not in BACKENDS]
    if unknown:
        raise SystemExit(f"unknown backend label(s) {unknown}; choose from {', '.join(BACKENDS)}")
    from mvss_geo.io_utils import atomic_write_json, atomic_write_text

    machine = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
               "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "open3d_threads": args.open3d_threads,
               "load_avg_start": os.getloadavg()}
    rows = []
    for name in [s.strip() for s in args.sequences.split(",") if s.strip()]:
        seq = load_sequence(name, Path(args.synth_dir), args.quick)
        print(f"== {name}: {len(seq)} frames, {seq[0].width}x{seq[0].height}", flush=True)
        base = None
        for label in labels:
            row = run_one(seq, label)
            row["sequence"] = name
            if label == "baseline":
                base = row
            row["ate_ratio"] = row["ate_rmse_m"] / base["ate_rmse_m"]
            row["time_ratio"] = row["ms_mean"] / base["ms_mean"]
            rows.append(row)
            print(table([row]).splitlines()[1], flush=True)
        del seq
    machine["load_avg_end"] = os.getloadavg()
    print()
    print(table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = "python benchmarks/bench_odometry.py " + " ".join(argv if argv is not None else sys.argv[1:])
    atomic_write_json(out, {"command": cmd, "machine": machine, "rows": rows})
    atomic_write_text(out.with_suffix(".md"), f"`{cmd}`\n\nmachine: {machine}\n\n{table(rows, markdown=True)}\n")
    print(f"\nwritten {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
