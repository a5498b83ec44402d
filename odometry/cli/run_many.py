"""`odometry run SEQUENCE... --out DIR`: several sequences tracked in a pool of worker processes.

Each sequence is tracked exactly as `odometry run SEQUENCE --out DIR/NAME.txt --report DIR/NAME.report.json`
would (same manifests, same checks), in its own worker process (spawned: Open3D and the backends keep
no state across sequences). A sequence that fails is reported with its error and the others go on;
DIR/summary.json lists every sequence's outcome, and the exit code is 1 when any failed.
"""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import multiprocessing
import os
from pathlib import Path

from mvss_geo.errors import ConfigError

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
    from odometry.cli.run import apply_open3d_threads, run_one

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
