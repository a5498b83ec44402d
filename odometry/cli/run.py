"""`odometry run SEQUENCE --backend NAME --out traj.txt`: track a sequence, write a TUM trajectory.

`odometry run SEQUENCE... --out DIR` (two or more sequences): each sequence is tracked in a pool of
worker processes (`--jobs`); DIR gets one TUM trajectory per sequence (NAME.txt, with its NAME.txt.run.json
and NAME.report.json) and summary.json. A sequence that fails is reported and the others go on; the exit
code is 1 when any failed."""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import multiprocessing
import os
from pathlib import Path

from mvss_geo.command_line import DEPTH_AS_STORED_HELP, FRAMES_HELP, INTRINSICS_HELP, nonnegative_int, positive_int
from mvss_geo.errors import ConfigError

#: --out is checked in `run` (a file for one sequence, a folder for several)
OUTPUTS = {"report": "file"}


def add_range_arguments(p: argparse.ArgumentParser, many: bool = False) -> None:
    if many:
        p.add_argument("sequence", nargs="+", metavar="SEQUENCE",
                       help="RGB-D sequence folder(s) (any layout open_sequence reads); several: --out is a folder")
    else:
        p.add_argument("sequence", help="RGB-D sequence folder (any layout open_sequence reads)")
    p.add_argument("--frames", default=None, metavar="START:STOP[:STEP]", help=FRAMES_HELP)
    p.add_argument("--start", type=nonnegative_int, default=0, help="first frame (older form of --frames START:)")
    p.add_argument("--end", type=positive_int, default=None, help="stop before this frame (older form of --frames :STOP)")
    p.add_argument("--stride", type=positive_int, default=1, help="take every n-th frame (older form of --frames ::STEP)")
    p.add_argument("--layout", default="auto", help="reader layout (auto-detected by default)")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--open3d-threads", type=nonnegative_int, default=0, metavar="N",
                   help="threads Open3D may use: 0 = all cores (real time; Open3D's parallel sums make runs "
                        "differ slightly); 1 = bit-reproducible trajectories, ~1.5x slower on 2 cores")


def open_input(args: argparse.Namespace):
    """The frames of SEQUENCE that --frames (or --start/--end/--stride), --layout and --intrinsics select."""
    from mvss_geo.command_line import reader_options
    from odometry.pipeline import open_range

    if args.frames:
        frames_to_range(args)

    return open_range(args.sequence, args.start, args.end, args.stride, args.layout,
                      **reader_options(args.intrinsics, args.depth_as_stored))


def frames_to_range(args: argparse.Namespace) -> None:
    """Set args.start/end/stride from --frames START:STOP[:STEP] (non-negative positions)."""
    from mvss_geo.command_line import parse_frame_range
    from mvss_geo.errors import ConfigError

    if (args.start, args.end, args.stride) != (0, None, 1):
        raise ConfigError("--frames and --start/--end/--stride: give one of the two")
    r = parse_frame_range(args.frames)
    if (r.start is not None and r.start < 0) or (r.stop is not None and r.stop < 1):
        raise ConfigError(f"--frames {args.frames!r}: START must be >= 0 and STOP >= 1 (positions in the sequence)")
    args.start, args.end, args.stride = r.start or 0, r.stop, r.step or 1


def apply_open3d_threads(args: argparse.Namespace) -> None:
    """Set every backend's Open3D thread limit (odometry.base.PoseSource.open3d_threads) for this process."""
    from odometry.base import PoseSource

    PoseSource.open3d_threads = int(args.open3d_threads)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_range_arguments(p, many=True)
    p.add_argument("--backend", default="posegraph", help="pose source (see `odometry backends`)")
    p.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE",
                   help="backend option, JSON values (e.g. -o method=Intensity -o downsample=2); an option the "
                        "backend does not take is an error listing those it does")
    p.add_argument("--out", required=True, help="output trajectory, TUM format (evo-compatible); its inputs and "
                   "options are recorded in OUT.run.json (docs/run-folders.md). Several sequences: a folder, one "
                   "NAME.txt per sequence (NAME: the sequence folder's name) and summary.json")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="several sequences: worker processes tracking at once (default: the CPU count, at most "
                        "one per sequence)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out even when it holds a trajectory of other inputs or options (or of no run)")
    p.add_argument("--report", help="write a JSON report (timing, unreliable frames, ATE/RPE if GT exists); several "
                   "sequences: always written, as OUT/NAME.report.json")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from mvss_geo.command_line import check_output_path

    if isinstance(args.sequence, list) and len(args.sequence) > 1:
        check_output_path(args.out, "folder")
        return run_many(args)
    if isinstance(args.sequence, list):
        args.sequence = args.sequence[0]
    check_output_path(args.out, "file")
    return run_one(args)


def run_one(args: argparse.Namespace, quiet: bool = False) -> dict:
    """Track one sequence into args.out (and args.report); returns the manifest's summary numbers.
    `quiet`: no printing, the result is returned (the multi-sequence workers)."""
    from mvss_geo.io_utils import atomic_write_json
    from mvss_geo.run_manifest import prepare_run_file, sequence_fingerprint
    from odometry.pipeline import evaluate_against_gt, parse_options, report, run_backend, write_trajectory
    from odometry.registry import check_options

    apply_open3d_threads(args)
    options = parse_options(args.option)
    check_options(args.backend, options)
    seq = open_input(args)
    manifest = prepare_run_file(
        args.out, "odometry run", inputs={"sequence": sequence_fingerprint(seq)},
        options={"backend": args.backend, "backend_options": options, "start": args.start, "end": args.end,
                 "stride": args.stride, "layout": args.layout},
        overwrite=args.overwrite, info={"open3d_threads": args.open3d_threads, "report": args.report})
    with manifest:
        traj = run_backend(seq, args.backend, options, progress=not args.no_progress)
        path, dropped = write_trajectory(args.out, traj,
                                         header=f"odometry run {args.sequence} --backend {args.backend}")
        ev = evaluate_against_gt(traj, seq)
        rep = report(traj, args.backend, options, seq, ev, dropped)
        if args.report:
            atomic_write_json(args.report, rep)
        summary = {"frames": len(traj), "unreliable": len(traj.unreliable),
                   "ate_rmse_m": ev["ate_m"]["rmse"] if ev else None}
        manifest.finish(**summary)
    if quiet:
        return {**summary, "trajectory": str(path), "ms_per_frame_median": rep["ms_per_frame"]["median"]}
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
        print(f"report: {args.report}")
    return 0


# ------------------------------------------------- several sequences: a pool of worker processes
# Each sequence is tracked exactly as `odometry run SEQUENCE --out DIR/NAME.txt --report DIR/NAME.report.json`
# would, in its own spawned worker; a failed sequence is reported and the others go on; DIR/summary.json lists
# every outcome, and the exit code is 1 when any failed.
SUMMARY = "summary.json"


def output_names(paths: list[str]) -> list[str]:
    """The trajectory name of each sequence: its folder's name (a clear error when two share one)."""
    names = [Path(p).resolve().name or str(p) for p in paths]
    seen: dict[str, str] = {}
    for p, n in zip(paths, names):
        if n in seen:
            raise ConfigError(f"odometry run: sequences {seen[n]} and {p} would both write {n}.txt; "
                              f"run them into separate --out folders")
        seen[n] = p
    return names


def track_one(options: dict) -> dict:
    """Worker: track one sequence (options: the parsed arguments of one single-sequence run)."""
    from mvss_geo.errors import MvssError

    args = argparse.Namespace(**options)
    try:
        apply_open3d_threads(args)
        return {"status": "finished", **run_one(args, quiet=True)}
    except MvssError as exc:
        return {"status": "failed", "error": str(exc)}
    except Exception as exc:  # a backend crash in one sequence must not hide the others' results
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}


def run_many(args: argparse.Namespace) -> int:
    from mvss_geo.io_utils import atomic_write_json
    from odometry.pipeline import parse_options
    from odometry.registry import check_options

    if args.report:
        raise ConfigError("--report: with several sequences each report is written as OUT/NAME.report.json")
    check_options(args.backend, parse_options(args.option))   # a bad backend or option stops before any work
    out = Path(args.out)
    names = output_names(args.sequence)
    out.mkdir(parents=True, exist_ok=True)
    jobs = min(len(names), args.jobs or os.cpu_count() or 1)
    base = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    tasks = {name: {**base, "sequence": seq, "out": str(out / f"{name}.txt"),
                    "report": str(out / f"{name}.report.json"), "no_progress": True}
             for name, seq in zip(names, args.sequence)}
    results: dict[str, dict] = {}
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc=f"odometry run ({jobs} processes)", unit="sequence")
    with futures.ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        pending = {pool.submit(track_one, opts): name for name, opts in tasks.items()}
        for fut in futures.as_completed(pending):
            name = pending[fut]
            try:
                res = fut.result()
            except futures.process.BrokenProcessPool as exc:   # a worker died (killed, out of memory)
                res = {"status": "failed", "error": f"worker process died: {exc}"}
            results[name] = {"sequence": tasks[name]["sequence"], **res}
            if bar is not None:
                bar.update(1)
            line = (f"{name}: {res['frames']} frames, {res['unreliable']} unreliable -> {res['trajectory']}"
                    if res["status"] == "finished" else f"{name}: FAILED: {res['error']}")
            (bar.write if bar is not None else print)(line)
    if bar is not None:
        bar.close()
    ordered = [{"name": n, **results[n]} for n in names]
    failed = [r for r in ordered if r["status"] != "finished"]
    atomic_write_json(out / SUMMARY, {"backend": args.backend, "sequences": ordered, "failed": len(failed)})
    print(f"{len(ordered) - len(failed)} of {len(ordered)} sequences tracked -> {out}; summary: {out / SUMMARY}")
    if failed:
        print(f"{len(failed)} failed: " + ", ".join(r["name"] for r in failed))
        return 1
    return 0
