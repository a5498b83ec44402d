"""`odometry compare SEQUENCE --backends a,b,c --out DIR`: side-by-side ATE/RPE/speed of several backends."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

from mvss_geo.command_line import positive_int

OUTPUTS = {"out": "folder"}

def add_arguments(p: argparse.ArgumentParser) -> None:
    from odometry.cli.run import add_range_arguments

    add_range_arguments(p)
    p.add_argument("--backends", default="rgbd,icp,kiss,posegraph",
                   help="comma-separated backends, options in parentheses: rgbd(method=Intensity;downsample=2),kiss")
    p.add_argument("--out", required=True, help="output folder: table.md, results.json, one TUM file and plot per backend")
    p.add_argument("--rpe-delta", type=positive_int, default=1, help="RPE frame delta")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", label).strip("_")


def run(args: argparse.Namespace) -> int:
    from mvss_geo.io_utils import atomic_write_json, atomic_write_text
    from odometry.pipeline import compare_backends, format_table, parse_backend_specs, write_trajectory
    from odometry.registry import check_options

    from odometry.cli.run import apply_open3d_threads, open_input

    apply_open3d_threads(args)
    specs = parse_backend_specs(args.backends)
    for _, name, options in specs:  # a mistyped option stops before any backend runs
        try:
            check_options(name, options)
        except ImportError:  # a plugged-in backend that cannot load: reported in its row
            pass
    seq = open_input(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = compare_backends(seq, specs, args.rpe_delta, progress=not args.no_progress)
    ates = []
    for r in results:
        if "_traj" in r:
            write_trajectory(out / f"traj_{_slug(r['label'])}.txt", r["_traj"], header=f"odometry compare: {r['label']}")
        if "_ate" in r:
            ates.append((r["label"], r["_ate"]))
    if ates:
        from mvss_geo.plots import plot_trajectories

        for label, a in ates:
            plot_trajectories(out / f"plot_{_slug(label)}.png", a.positions_ref, [a.positions_est_aligned],
                              labels=[label], errors=a.errors, title=f"{label}: ATE rmse {a.rmse * 100:.2f} cm")
        plot_trajectories(out / "plot_all.png", ates[0][1].positions_ref, [a.positions_est_aligned for _, a in ates],
                          labels=[lab for lab, _ in ates], title=f"{seq.name or args.sequence}: all backends (SE(3)-aligned)")
    table = format_table(results)
    print(table)
    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    cmd = (f"odometry compare {args.sequence} --frames {args.start}:{'' if args.end is None else args.end}:{args.stride} "
           f"--backends '{args.backends}' --out {args.out}")
    atomic_write_json(out / "results.json", {"sequence": str(args.sequence), "frames": len(seq), "command": cmd,
                                             "results": clean})
    atomic_write_text(out / "table.md", f"# odometry compare\n\n`{cmd}`\n\n{format_table(results, markdown=True)}\n\n"
                      "ATE: SE(3)-aligned RMSE against the sequence ground truth; RPE: per-frame RMSE; "
                      "ms/frame: backend time per frame (not counting disk reads).\n")
    print(f"written: {out}/table.md, results.json, traj_*.txt" + (", plot_*.png" if ates else ""))
    return 1 if all("error" in r for r in results) else 0
