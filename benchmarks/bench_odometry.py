"""Benchmark of the geometric pose backends against plain Open3D odometry, by their WORST case.

Per sequence and backend: ATE RMSE / max (SE(3)-aligned, against the sequence's ground truth),
RPE per frame, mean ms/frame, and the ratios against the baseline (plain Open3D tensor
frame-to-frame Hybrid odometry, default criteria, identity init) measured in the same run. The
headline table gives each backend's WORST ATE ratio over every sequence and window run, next to its
mean ratio and its speed relative to the baseline. Frames are loaded into memory first, so the
timings are the backends' own (no disk reads).

    python benchmarks/bench_odometry.py --sequences real --backends baseline,kiss,posegraph --open3d-threads 1
    python benchmarks/bench_odometry.py --sequences kitchen-0-99,tote --backends baseline,posegraph
    python benchmarks/bench_odometry.py --summary runs/odometry/a.json runs/odometry/b.json   # merge runs
    python benchmarks/bench_odometry.py --quick               # 60 frames per sequence, a smoke run
    python benchmarks/bench_odometry.py --sequences real --backends 'kiss,kiss(voxel_per_depth=0.025)'   # an option

Sequences (comma-separated, or a preset):
  kitchen-A-B    7-Scenes redkitchen frames A..B (inclusive); `kitchen` = kitchen-0-299
  tote           the 50-frame tote sample (estimated reference poses); its one-pixel depth gaps filled, as
                 every reader does on such depth (mvss_geo.depth_gaps)
  tote-as-stored the same with its depth as stored (34 % of the pixels valid, in a lattice)
  synth, synth1  a 256-frame synthetic `target` scene (realistic depth noise) of mvss_geo.synth, seed 0 / 1,
                 rendered once into --synth-dir (seed 1: --synth-dir + "_seed1")
  synth-fast     every 4th frame of synth (4x the motion per frame)
  synth-repeat   synth with every 8th frame's depth and colour a copy of the previous frame (stale sensor frames)
  presets: windows = kitchen-0-99,kitchen-100-199,kitchen-200-299,kitchen-0-149,kitchen-150-299,kitchen;
           real = windows,tote; synthetic = synth,synth1,synth-fast,synth-repeat; all = real,synthetic

`--agreement` adds, per sequence, the backends' agreement with each other and with the reference:
ATE RMSE (SE(3)-aligned) and RPE per frame of every pair of trajectories. Estimators that agree with
each other far better than with the reference show an error floor of the reference itself. Below it,
each trajectory's own error is estimated from those distances alone (the "N-cornered hat" of clock
comparisons: with independent errors, ATE(a, b)^2 ~ e_a^2 + e_b^2 for every pair, solved for e >= 0 by
least squares), the reference's among them. Backends that share a front end (posegraph and fusion)
have correlated errors and bias it: compare backends of different kinds (colour, depth, frame-to-model).

fps = 1000 / mean ms per frame (posegraph's keyframes and its final Levenberg-Marquardt make the mean
the honest throughput); speed/base = the baseline's mean ms / the backend's (>= 1: at least as fast).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from odometry.pipeline import parse_backend_specs

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MVSS_SHARED_DATA", ROOT.parent / "shared" / "data"))

#: label -> (backend, options)
BACKENDS = {
    # plain Open3D: its own rgbd_odometry_multi_scale (nearest-pixel target lookup), default criteria
    "baseline": ("rgbd", {"engine": "open3d", "criteria_iterations": [10, 5, 3], "constant_velocity": False,
                          "information": False}),
    "rgbd": ("rgbd", {}),
    # the consecutive-edge front end of `posegraph` (its DEFAULT_FRONTEND), run on its own
    "rgbd-320": ("rgbd", {"downsample": 2, "source_stride": 2}),
    "icp": ("icp", {}),
    "kiss": ("kiss", {}),
    "model": ("model", {}),
    "posegraph": ("posegraph", {}),
    "fusion": ("fusion", {}),
}
DEFAULT_BACKENDS = "baseline,rgbd,icp,kiss,model,posegraph"
WINDOWS = "kitchen-0-99,kitchen-100-199,kitchen-200-299,kitchen-0-149,kitchen-150-299,kitchen"
PRESETS = {"windows": WINDOWS, "real": WINDOWS + ",tote", "synthetic": "synth,synth1,synth-fast,synth-repeat"}
PRESETS["all"] = PRESETS["real"] + "," + PRESETS["synthetic"]


def expand(names: str) -> list[str]:
    """Comma-separated sequence names with presets expanded (order kept, duplicates dropped)."""
    out: list[str] = []
    for n in (s.strip() for s in names.split(",")):
        for m in (PRESETS[n].split(",") if n in PRESETS else [n] if n else []):
            if m not in out:
                out.append(m)
    return out


def _synth_sequence(seed: int, synth_dir: Path):
    from mvss_geo.datasets import open_sequence

    if seed:
        synth_dir = synth_dir.with_name(synth_dir.name + f"_seed{seed}")
    if not any(synth_dir.glob("scenes/scene_*/*/COMPLETE")):
        from mvss_geo.datasets.graspnet_writer import write_dataset
        from mvss_geo.synth import SynthConfig

        print(f"rendering the synthetic target scene (seed {seed}) into {synth_dir} (once) ...", flush=True)
        write_dataset(synth_dir, SynthConfig.for_domain("target"), scenes=1, frames=256, seed=seed, split="all")
    scene = sorted(synth_dir.glob("scenes/scene_*"))[0]
    cams = [c for c in sorted(scene.iterdir()) if (c / "rgb").is_dir()]
    return open_sequence(cams[0])


def load_sequence(name: str, synth_dir: Path, quick: bool = False):
    """An InMemorySequence of the named benchmark sequence (frames decoded up front)."""
    from mvss_geo.datasets import SubsetSequence, open_sequence
    from mvss_geo.frame import InMemorySequence

    repeat = False
    if name.startswith("kitchen"):
        seq = open_sequence(SHARED / "7scenes-redkitchen")
        parts = name.split("-")[1:]
        if not parts:
            lo, hi = 0, 299
        elif len(parts) == 2 and all(p.isdigit() for p in parts):
            lo, hi = map(int, parts)
        else:
            raise SystemExit(f"sequence {name!r}: expected kitchen-A-B (frames A..B)")
        if not 0 <= lo < hi < len(seq):
            raise SystemExit(f"sequence {name!r}: frames {lo}..{hi} outside 0..{len(seq) - 1}")
        idx = range(lo, hi + 1)
    elif name in ("tote", "tote-as-stored"):
        seq = open_sequence(SHARED / "tote-sample", fill_depth_gaps="auto" if name == "tote" else False)
        idx = range(len(seq))
    elif name in ("synth", "synth1", "synth-fast", "synth-repeat"):
        seq = _synth_sequence(1 if name == "synth1" else 0, synth_dir)
        idx = range(0, len(seq), 4 if name == "synth-fast" else 1)
        repeat = name == "synth-repeat"
    else:
        raise SystemExit(f"unknown sequence {name!r}; see --help")
    if quick:
        idx = idx[:60]
    seq = SubsetSequence(seq, list(idx))
    frames = [seq[i] for i in range(len(seq))]
    if repeat:  # a stale sensor frame: the previous images again, under this frame's time and reference pose
        for k in range(8, len(frames), 8):
            frames[k] = dataclasses.replace(frames[k - 1], timestamp=frames[k].timestamp,
                                            T_world_cam=frames[k].T_world_cam, name=frames[k].name)
    return InMemorySequence(frames=frames, name=name)


def backend_spec(label: str) -> tuple[str, dict]:
    """(backend, options) of a label: one of BACKENDS, or a backend with options, `kiss(voxel_per_depth=0.02)`
    (options in parentheses, `;`-separated, as `odometry compare --backends` reads them)."""
    from odometry.registry import available, check_options

    if label in BACKENDS:
        return BACKENDS[label]
    (_, backend, options), = parse_backend_specs(label)
    if backend not in available():
        raise SystemExit(f"unknown backend {backend!r} in {label!r}; labels: {', '.join(BACKENDS)}, or one of "
                         f"{', '.join(available())} with options in parentheses")
    check_options(backend, options)
    return backend, options


def run_one(seq, label: str, keep_trajectory: bool = False) -> dict:
    from mvss_geo.errors import TrajectoryError
    from mvss_geo.metrics import ate, rpe
    from odometry.registry import create

    backend, options = backend_spec(label)
    src = create(backend, **options)
    t0 = time.perf_counter()
    traj = src.track(seq)
    wall = time.perf_counter() - t0
    nan = float("nan")
    try:
        a = ate(seq.gt_poses, traj.T_world_cam, align="se3")
        r = rpe(seq.gt_poses, traj.T_world_cam, delta=1)
        err = (a.rmse, a.stats.max, r.trans.rmse, r.rot_deg.rmse)
    except TrajectoryError as exc:  # e.g. every frame lost: nothing to align
        err = (nan, nan, nan, nan)
        print(f"   {label}: {exc}", flush=True)
    ms = np.asarray(traj.ms_per_frame)
    return {"label": label, "backend": backend, "options": options, "frames": len(traj),
            "ate_rmse_m": err[0], "ate_max_m": err[1], "rpe_trans_rmse_m": err[2],
            "rpe_rot_rmse_deg": err[3], "ms_median": float(np.median(ms)), "ms_mean": float(ms.mean()),
            "wall_s": wall, "unreliable": len(traj.unreliable),
            "unreliable_frames": [(int(i), why) for i, why in traj.unreliable][:20],
            **({"T_world_cam": traj.T_world_cam} if keep_trajectory else {})}


def agreement(poses: dict[str, np.ndarray]) -> dict[str, dict[str, tuple[float, float]]]:
    """{a: {b: (ATE rmse m, RPE trans rmse m per frame)}} of trajectory b against trajectory a, every pair."""
    from mvss_geo.errors import TrajectoryError
    from mvss_geo.metrics import ate, rpe

    out: dict[str, dict[str, tuple[float, float]]] = {}
    for a, Ta in poses.items():
        out[a] = {}
        for b, Tb in poses.items():
            if a == b:
                continue
            try:
                out[a][b] = (ate(Ta, Tb, align="se3").rmse, rpe(Ta, Tb, delta=1).trans.rmse)
            except TrajectoryError:
                out[a][b] = (float("nan"), float("nan"))
    return out


def own_errors(matrix: dict[str, dict[str, tuple[float, float]]]) -> dict[str, float]:
    """Each trajectory's own ATE (m) estimated from the pairwise ATEs alone (N-cornered hat, see above):
    non-negative least squares on ATE(a, b)^2 = e_a^2 + e_b^2 over every pair; needs 3 trajectories."""
    from itertools import combinations

    from scipy.optimize import nnls

    names = [n for n in matrix if all(np.isfinite(matrix[n][m][0]) for m in matrix if m != n)]
    if len(names) < 3:
        return {}
    pairs = list(combinations(range(len(names)), 2))
    A = np.zeros((len(pairs), len(names)))
    for r, (i, j) in enumerate(pairs):
        A[r, [i, j]] = 1.0
    b = np.array([matrix[names[i]][names[j]][0] ** 2 for i, j in pairs])
    e2, _ = nnls(A, b)
    return {n: float(np.sqrt(v)) for n, v in zip(names, e2)}


def agreement_table(matrix: dict[str, dict[str, tuple[float, float]]], markdown: bool = False) -> str:
    """ATE cm / RPE mm per frame between every pair (symmetric up to the alignment)."""
    names = list(matrix)
    cells = [[a, ""] + ["-" if a == b else f"{matrix[a][b][0] * 100:.2f} / {matrix[a][b][1] * 1000:.1f}"
                        for b in names] for a in names]
    own = own_errors(matrix)
    if own:
        cells.append(["own ATE (est.)", ""] + [f"{own[n] * 100:.2f}" if n in own else "-" for n in names])
    return _fmt_table(["ATE cm / RPE mm", ""] + names, cells, markdown)


def _fmt_table(head: list[str], cells: list[list[str]], markdown: bool) -> str:
    if markdown:
        return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                         + ["| " + " | ".join(c) + " |" for c in cells])
    w = [max(len(h), *(len(c[k]) for c in cells)) if cells else len(h) for k, h in enumerate(head)]
    line = lambda c: "  ".join(x.rjust(w[k]) if k > 1 else x.ljust(w[k]) for k, x in enumerate(c))  # noqa: E731
    return "\n".join([line(head)] + [line(c) for c in cells])


def table(rows: list[dict], markdown: bool = False) -> str:
    """One line per (sequence, backend)."""
    head = ["sequence", "backend", "ATE rmse cm", "ATE max cm", "RPE mm", "RPE deg", "ms mean", "fps",
            "ATE/base", "speed/base", "unrel."]
    cells = [[r["sequence"], r["label"], f"{r['ate_rmse_m'] * 100:.2f}", f"{r['ate_max_m'] * 100:.2f}",
              f"{r['rpe_trans_rmse_m'] * 1000:.2f}", f"{r['rpe_rot_rmse_deg']:.3f}", f"{r['ms_mean']:.1f}",
              f"{1000 / r['ms_mean']:.1f}", f"{r.get('ate_ratio', float('nan')):.2f}",
              f"{r.get('speed_ratio', float('nan')):.2f}", str(r["unreliable"])] for r in rows]
    return _fmt_table(head, cells, markdown)


def pivot_table(rows: list[dict], markdown: bool = False) -> str:
    """ATE RMSE cm (ratio to the baseline) with one line per sequence and one column per backend."""
    labels = list(dict.fromkeys(r["label"] for r in rows))
    seqs = list(dict.fromkeys(r["sequence"] for r in rows))
    at = {(r["sequence"], r["label"]): r for r in rows}
    cells = [[s, str(at[(s, labels[0])]["frames"]) if (s, labels[0]) in at else ""]
             + [f"{at[(s, b)]['ate_rmse_m'] * 100:.2f} ({at[(s, b)]['ate_ratio']:.2f})" if (s, b) in at else "-"
                for b in labels] for s in seqs]
    return _fmt_table(["sequence", "frames"] + labels, cells, markdown)


def summary(rows: list[dict]) -> list[dict]:
    """Per backend: worst and mean ATE ratio to the baseline over every sequence it ran, and speed."""
    out = []
    for label in dict.fromkeys(r["label"] for r in rows):
        mine = [r for r in rows if r["label"] == label and np.isfinite(r.get("ate_ratio", np.nan))]
        if not mine:
            continue
        ratios = np.array([r["ate_ratio"] for r in mine])
        worst = mine[int(np.argmax(ratios))]
        speed = np.array([r["speed_ratio"] for r in mine])
        out.append({"label": label, "sequences": len(mine), "worst_ratio": float(ratios.max()),
                    "worst_on": worst["sequence"], "mean_ratio": float(ratios.mean()),
                    "worse_than_base": [r["sequence"] for r in mine if r["ate_ratio"] > 1.0],
                    "speed_min": float(speed.min()), "speed_median": float(np.median(speed)),
                    "mean_ate_cm": float(np.mean([r["ate_rmse_m"] for r in mine]) * 100)})
    return sorted(out, key=lambda s: s["worst_ratio"])


def summary_table(rows: list[dict], markdown: bool = False) -> str:
    head = ["backend", "seqs", "WORST ATE/base", "on", "mean ATE/base", "mean ATE cm", "speed/base min",
            "speed/base median", "worse than base on"]
    cells = [[s["label"], str(s["sequences"]), f"{s['worst_ratio']:.2f}", s["worst_on"], f"{s['mean_ratio']:.2f}",
              f"{s['mean_ate_cm']:.2f}", f"{s['speed_min']:.2f}", f"{s['speed_median']:.2f}",
              ",".join(s["worse_than_base"]) or "-"] for s in summary(rows)]
    return _fmt_table(head, cells, markdown)


def write_outputs(out: Path, cmd: str, machine: dict, rows: list[dict], agreements: Optional[dict] = None) -> None:
    from mvss_geo.io_utils import atomic_write_json, atomic_write_text

    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, {"command": cmd, "machine": machine, "rows": rows, "summary": summary(rows),
                            **({"agreement": agreements} if agreements else {})})
    md = (f"`{cmd}`\n\nmachine: {machine}\n\n## Worst case per backend\n\n{summary_table(rows, True)}\n\n"
          f"## ATE cm (ratio to the baseline)\n\n{pivot_table(rows, True)}\n\n## Per sequence\n\n{table(rows, True)}\n")
    for name, matrix in (agreements or {}).items():
        md += f"\n## Agreement on {name}\n\n{agreement_table(matrix, True)}\n"
    atomic_write_text(out.with_suffix(".md"), md)
    print(f"\nwritten {out} and {out.with_suffix('.md')}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", default="real", help="sequence names or presets (see above)")
    p.add_argument("--backends", default=DEFAULT_BACKENDS,
                   help=f"labels from: {', '.join(BACKENDS)}; or a backend with options, 'kiss(voxel_per_depth=0.02)'")
    p.add_argument("--out", default=str(ROOT / "runs" / "odometry" / "bench.json"))
    p.add_argument("--synth-dir", default=str(ROOT / "runs" / "odometry" / "synth_target"))
    p.add_argument("--quick", action="store_true", help="60 frames per sequence")
    p.add_argument("--open3d-threads", type=int, default=0,
                   help="Open3D thread limit of every backend (0: all cores, the backends' default; 1: reproducible)")
    p.add_argument("--agreement", action="store_true",
                   help="also the ATE / RPE of every pair of backends and of the reference (see above)")
    p.add_argument("--summary", nargs="+", metavar="JSON",
                   help="run nothing: merge the rows of earlier runs' JSON files and print the tables")
    args = p.parse_args(argv)
    cmd = "python benchmarks/bench_odometry.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.summary:
        rows = [r for f in args.summary for r in json.loads(Path(f).read_text())["rows"]]
        print(table(rows) + "\n\n" + pivot_table(rows) + "\n\n" + summary_table(rows))
        write_outputs(Path(args.out), cmd, {"merged": args.summary}, rows)
        return 0
    from odometry.base import PoseSource

    PoseSource.open3d_threads = args.open3d_threads
    labels = [label for label, _, _ in parse_backend_specs(args.backends)]
    if "baseline" not in labels:
        labels.insert(0, "baseline")
    for label in labels:
        backend_spec(label)
    machine = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
               "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "open3d_threads": args.open3d_threads,
               "load_avg_start": os.getloadavg()}
    rows, agreements = [], {}
    for name in expand(args.sequences):
        seq = load_sequence(name, Path(args.synth_dir), args.quick)
        print(f"== {name}: {len(seq)} frames, {seq[0].width}x{seq[0].height}", flush=True)
        base = None
        for label in labels:
            row = run_one(seq, label, keep_trajectory=args.agreement)
            row["sequence"] = name
            if label == "baseline":
                base = row
            row["ate_ratio"] = row["ate_rmse_m"] / base["ate_rmse_m"]
            row["speed_ratio"] = base["ms_mean"] / row["ms_mean"]
            rows.append(row)
            print(table([row]).splitlines()[1], flush=True)
        if args.agreement:
            mine = [r for r in rows if r["sequence"] == name]
            poses = {"reference": np.asarray(seq.gt_poses)} if seq.gt_poses is not None else {}
            poses |= {r["label"]: r.pop("T_world_cam") for r in mine}
            agreements[name] = {a: {b: list(v) for b, v in row.items()} for a, row in agreement(poses).items()}
            print(f"\n{name}: agreement\n{agreement_table(agreements[name])}\n", flush=True)
        del seq
    machine["load_avg_end"] = os.getloadavg()
    print("\n" + table(rows) + "\n\n" + pivot_table(rows) + "\n\n" + summary_table(rows))
    write_outputs(Path(args.out), cmd, machine, rows, agreements)
    return 0


if __name__ == "__main__":
    sys.exit(main())
