"""What the `odometry run` and `odometry compare` commands do, as library functions.

    from odometry.pipeline import open_range, run_backend, write_trajectory
    seq = open_range("../shared/data/7scenes-redkitchen", 0, 300)
    traj = run_backend(seq, "posegraph")
    write_trajectory("traj.txt", traj)
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from mvss_geo.command_line import parse_key_values
from mvss_geo.errors import ConfigError, TrajectoryError
from mvss_geo.frame import RGBDSequence
from odometry.base import Trajectory

log = logging.getLogger(__name__)


def open_range(path: Union[str, Path], start: int = 0, end: Optional[int] = None, stride: int = 1,
               layout: str = "auto", **options) -> RGBDSequence:
    """`open_sequence(path, layout, **options)` restricted to frames start:end:stride (positions, end exclusive)."""
    from mvss_geo.datasets import SubsetSequence, open_sequence

    seq = open_sequence(path, layout=layout, **options)
    n = len(seq)
    if stride < 1:
        raise ConfigError(f"{path}: stride must be >= 1, got {stride}")
    idx = list(range(n))[start:end:stride]
    if not idx:
        raise ConfigError(f"{path}: frames {start}:{end}:{stride} select nothing out of {n}")
    if len(idx) == n:
        return seq
    return SubsetSequence(seq, idx)


def parse_options(pairs: Sequence[str]) -> dict:
    """["key=value", ...] -> dict of backend options (values parsed as JSON where they parse)."""
    return parse_key_values(pairs, "backend option")


def run_backend(sequence: RGBDSequence, backend: str, options: Optional[dict] = None, progress: bool = False) -> Trajectory:
    """Create `backend` with `options` and track the whole sequence."""
    from odometry.registry import create

    source = create(backend, **(options or {}))
    t0 = time.perf_counter()
    traj = source.track(sequence, progress=progress)
    log.info("%s: %d frames in %.1f s (median %.1f ms/frame), %d unreliable", backend, len(traj),
             time.perf_counter() - t0, float(np.median(traj.ms_per_frame)), len(traj.unreliable))
    return traj


def tum_rows(traj: Trajectory) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Timestamps and poses in time order for a TUM file, and the frames left out.

    Rows are sorted by timestamp (stable); a frame whose timestamp repeats an earlier
    one, or whose pose is not finite, is left out (TUM files need one pose per time).
    """
    ts = np.asarray(traj.timestamps, dtype=np.float64)
    order = np.argsort(ts, kind="stable")
    keep, dropped, seen = [], [], set()
    for i in order:
        if ts[i] in seen or not np.all(np.isfinite(traj.T_world_cam[i])) or not np.isfinite(ts[i]):
            dropped.append(int(i))
            continue
        seen.add(ts[i])
        keep.append(int(i))
    return ts[keep], traj.T_world_cam[keep], dropped


def write_trajectory(path: Union[str, Path], traj: Trajectory, header: str = "") -> tuple[Path, list[int]]:
    """Write `traj` as a TUM file atomically; returns the path and the frames left out (see `tum_rows`)."""
    from mvss_geo.trajectory_io import write_tum

    ts, T, dropped = tum_rows(traj)
    if len(ts) == 0:
        raise TrajectoryError(f"{path}: no pose to write")
    lines = [header] if header else []
    lines.append(f"{len(traj.unreliable)} of {len(traj)} frames flagged unreliable (see the report)")
    if dropped:
        lines.append(f"left out (repeated timestamp or no pose): frames {dropped}")
    return write_tum(path, ts, T, "\n".join(lines)), dropped


def evaluate_against_gt(traj: Trajectory, sequence: RGBDSequence, rpe_delta: int = 1) -> Optional[dict]:
    """ATE (SE(3)-aligned) and RPE of `traj` against the sequence's ground truth, or None without one.

    Frames are matched by position (both come from the same sequence); frames without
    a ground-truth pose (NaN) are skipped by the metrics.
    """
    from mvss_geo.metrics import ate, rpe

    gt = sequence.gt_poses
    if gt is None or not np.isfinite(gt).all(axis=(1, 2)).any():
        return None
    a = ate(gt, traj.T_world_cam, align="se3")
    r = rpe(gt, traj.T_world_cam, delta=rpe_delta)
    return {"ate_m": a.stats.as_dict(), "rpe": {"delta_frames": rpe_delta, "trans_m": r.trans.as_dict(),
                                                 "rot_deg": r.rot_deg.as_dict()}, "_ate": a}


def report(traj: Trajectory, backend: str, options: dict, sequence: RGBDSequence,
           evaluation: Optional[dict] = None, dropped: Sequence[int] = ()) -> dict:
    """JSON-ready run report: settings, timing, unreliable frames with reasons, metrics if any."""
    ms = np.asarray(traj.ms_per_frame, dtype=np.float64)
    rep = {
        "sequence": str(sequence.path), "frames": len(traj), "backend": backend, "options": options,
        "depth_gaps_filled": bool(getattr(sequence, "fills_depth_gaps", False)),
        "ms_per_frame": {"median": float(np.median(ms)), "mean": float(np.mean(ms)), "max": float(np.max(ms)),
                         "total_s": float(ms.sum() / 1000)},
        "unreliable": [{"index": i, "frame": traj.frame_names[i] if i < len(traj.frame_names) else str(i),
                        "reason": r} for i, r in traj.unreliable],
        "left_out_of_tum": list(dropped),
    }
    if evaluation:
        rep["metrics"] = {k: v for k, v in evaluation.items() if not k.startswith("_")}
    return rep


def parse_backend_specs(text: str) -> list[tuple[str, str, dict]]:
    """"a,b(k=v;k2=v2),c" -> [(label, name, options)]; option values as in `parse_options`."""
    specs, depth, cur = [], 0, ""
    for ch in text:
        if ch == "," and depth == 0:
            specs.append(cur)
            cur = ""
            continue
        depth += (ch == "(") - (ch == ")")
        cur += ch
    specs.append(cur)
    out = []
    for s in (s.strip() for s in specs):
        if not s:
            continue
        if "(" in s:
            if not s.endswith(")"):
                raise ConfigError(f"backend spec {s!r}: expected name(key=value;...)")
            name, inner = s[:-1].split("(", 1)
            out.append((s, name.strip(), parse_options([p for p in inner.split(";") if p.strip()])))
        else:
            out.append((s, s, {}))
    if not out:
        raise ConfigError("no backend given")
    return out


def compare_backends(sequence: RGBDSequence, specs: Sequence[tuple[str, str, dict]], rpe_delta: int = 1,
                     progress: bool = False) -> list[dict]:
    """Run each (label, name, options) on `sequence`; one result dict per backend.

    Each dict has label, backend, options, frames, unreliable (count), ms_per_frame_median,
    and where the sequence has ground truth ate_rmse_m, ate_max_m, rpe_trans_rmse_m,
    rpe_rot_rmse_deg; "_traj" and "_ate" hold the objects (for plots). A backend that
    fails is reported with "error" instead of stopping the comparison.
    """
    from mvss_geo.errors import MvssError

    results = []
    for label, name, options in specs:
        row: dict = {"label": label, "backend": name, "options": options}
        try:
            traj = run_backend(sequence, name, options, progress=progress)
        except MvssError as exc:
            row["error"] = str(exc)
            results.append(row)
            continue
        row.update(frames=len(traj), unreliable=len(traj.unreliable),
                   ms_per_frame_median=float(np.median(traj.ms_per_frame)), _traj=traj)
        try:
            ev = evaluate_against_gt(traj, sequence, rpe_delta)
        except MvssError as exc:  # e.g. a trajectory that cannot be aligned: report, keep comparing
            row["error"] = f"evaluation failed: {exc}"
            results.append(row)
            continue
        if ev:
            row.update(ate_rmse_m=ev["ate_m"]["rmse"], ate_max_m=ev["ate_m"]["max"],
                       rpe_trans_rmse_m=ev["rpe"]["trans_m"]["rmse"], rpe_rot_rmse_deg=ev["rpe"]["rot_deg"]["rmse"],
                       _ate=ev["_ate"])
        results.append(row)
    return results


def format_table(results: Sequence[dict], markdown: bool = False) -> str:
    """A fixed-width (or Markdown) table of `compare_backends` results."""
    head = ["backend", "ATE rmse (cm)", "ATE max (cm)", "RPE (mm/frame)", "RPE (deg)", "ms/frame (median)",
            "unreliable"]

    def cells(r):
        if "error" in r:
            return [r["label"], "error: " + r["error"][:60], "", "", "", "", ""]
        f = lambda k, s, fmt: (fmt % (r[k] * s)) if k in r else "-"  # noqa: E731
        return [r["label"], f("ate_rmse_m", 100, "%.2f"), f("ate_max_m", 100, "%.2f"), f("rpe_trans_rmse_m", 1000, "%.2f"),
                f("rpe_rot_rmse_deg", 1, "%.3f"), "%.1f" % r["ms_per_frame_median"], str(r["unreliable"])]

    rows = [cells(r) for r in results]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(c) + " |" for c in rows]
        return "\n".join(lines)
    w = [max(len(h), *(len(c[k]) for c in rows)) for k, h in enumerate(head)]
    fmt = lambda c: "  ".join(x.ljust(w[k]) if k == 0 else x.rjust(w[k]) for k, x in enumerate(c))  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * x for x in w])] + [fmt(c) for c in rows])
