"""TUM trajectory files: one pose a line, `timestamp tx ty tz qx qy qz qw` (quaternion qw last),
`#` comments. The same format `evo` reads (`evo_ape tum GT EST`)."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Union

import numpy as np

from mvss_geo.errors import TrajectoryError
from mvss_geo.geometry import pose_to_tum, tum_to_pose
from mvss_geo.io_utils import atomic_write_text

PathLike = Union[str, Path]

log = logging.getLogger(__name__)


def read_tum(path: PathLike, sort: bool = True, repeats: str = "error") -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory.

    Args:
        sort: a file whose timestamps are not increasing is sorted by time (stable), with a
            warning naming the first line out of order; False: that is a TrajectoryError.
        repeats: a timestamp on several lines is a TrajectoryError naming them ("error"), or
            only its first line is kept, with a warning ("first": for published references,
            e.g. TUM fr2/desk's ground truth repeats one time).
    Returns:
        timestamps: (N,) float64 seconds, increasing.
        T_world_cam: N x 4 x 4 float64 camera-to-world poses (quaternions normalised).
    Raises:
        TrajectoryError: the file is missing, a line has not 8 numbers (file and line named),
            a quaternion is zero, or (repeats="error") a timestamp repeats (the lines named: a
            TUM file holds one pose per time, and association would match one reference pose twice).
    """
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError(f"{path}: trajectory file not found")
    rows, linenos = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise TrajectoryError(f"{path}:{lineno}: expected 8 columns (timestamp tx ty tz qx qy qz qw), "
                                  f"got {len(parts)}: {line[:80]!r}")
        try:
            rows.append([float(x) for x in parts])
        except ValueError:
            raise TrajectoryError(f"{path}:{lineno}: not a number in {line[:80]!r}") from None
        linenos.append(lineno)
    data = np.array(rows, dtype=np.float64).reshape(-1, 8)
    lines = np.array(linenos, dtype=np.int64)
    if not np.all(np.isfinite(data)):
        bad = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
        raise TrajectoryError(f"{path}: pose {bad} (data line {bad + 1}) contains NaN/inf")
    norms = np.linalg.norm(data[:, 4:8], axis=1)
    if np.any(norms < 1e-9):
        bad = int(np.flatnonzero(norms < 1e-9)[0])
        raise TrajectoryError(f"{path}: pose {bad} (data line {bad + 1}) has a zero quaternion")
    if repeats not in ("error", "first"):
        raise ValueError(f"repeats must be 'error' or 'first', got {repeats!r}")
    data = _in_time_order(path, data, lines, sort, repeats == "first")
    return data[:, 0].copy(), tum_to_pose(data[:, 1:])


def _in_time_order(path: Path, data: np.ndarray, lines: np.ndarray, sort: bool, keep_first: bool) -> np.ndarray:
    """Rows of `data` (timestamp first) by increasing time; a repeated timestamp is an error, or
    (keep_first) only its first line in the file is kept."""
    t = data[:, 0]
    order = np.argsort(t, kind="stable")
    ts = t[order]
    same = np.flatnonzero(ts[1:] == ts[:-1])
    if same.size:
        k = int(same[0])
        dup = lines[order[(ts == ts[k])]]
        msg = (f"{path}: timestamp {ts[k]:.6f} appears on lines {', '.join(map(str, dup[:5]))}"
               + (f" and {len(dup) - 5} more" if len(dup) > 5 else "")
               + f" ({int(same.size)} repeated timestamp(s) in all)")
        if not keep_first:
            raise TrajectoryError(msg + "; a TUM file holds one pose per time")
        log.warning("%s: the first line of each is kept", msg)
        keep = np.ones(len(t), dtype=bool)
        keep[order[same + 1]] = False  # stable sort: the later lines of each repeated time
        data, lines = data[keep], lines[keep]
        t = data[:, 0]
        order = np.argsort(t, kind="stable")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        first = int(back[0]) + 1
        msg = (f"{path}:{lines[first]}: timestamp {t[first]:.6f} is earlier than the line before it "
               f"({lines[first - 1]}: {t[first - 1]:.6f}); {int(back.size)} step(s) back in time in all")
        if not sort:
            raise TrajectoryError(msg)
        log.warning("%s: poses sorted by time", msg)
        return data[order]
    return data


def format_tum(timestamps: np.ndarray, T_world_cam: np.ndarray, header: str = "") -> str:
    """TUM text for N timestamps and N x 4 x 4 poses (NaN poses are skipped)."""
    timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    if len(timestamps) != len(T):
        raise TrajectoryError(f"{len(timestamps)} timestamps for {len(T)} poses")
    ok = np.isfinite(T).all(axis=(1, 2))
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    lines.append("# timestamp tx ty tz qx qy qz qw")
    if ok.any():
        rows = pose_to_tum(T[ok])
        for t, r in zip(timestamps[ok], rows):
            lines.append(f"{t:.6f} " + " ".join(f"{x:.9f}" for x in r))
    return "\n".join(lines) + "\n"


def write_tum(path: PathLike, timestamps: np.ndarray, T_world_cam: np.ndarray, header: str = "") -> Path:
    """Write a TUM trajectory atomically (poses with NaNs are left out); returns the path."""
    return atomic_write_text(path, format_tum(timestamps, T_world_cam, header))
