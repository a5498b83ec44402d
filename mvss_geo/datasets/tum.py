"""TUM RGB-D benchmark layout: `rgb.txt`, `depth.txt` (lines `timestamp relative/path.png`, `#`
comments), optional `groundtruth.txt` (`timestamp tx ty tz qx qy qz qw`), depth PNGs uint16 with
5000 units per metre.

Colour and depth are associated like TUM's `associate.py`: candidate pairs within `max_dt`
seconds, taken greedily by increasing time difference, each image used once. Ground truth is
the nearest pose within `max_dt_gt` of the colour timestamp (NaN rows where none).
K: given, or the Freiburg calibration picked from the folder name (fr1/fr2/fr3), else the
ROS default 525/525/319.5/239.5 (logged).
"""
from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Optional, Union

import numpy as np

from mvss_geo.datasets.base import FileSequence, FrameFiles, K_from_params
from mvss_geo.errors import DataError
from mvss_geo.frame import validate_intrinsics

log = logging.getLogger(__name__)

#: fx, fy, cx, cy of the TUM RGB-D cameras (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)
FREIBURG_K = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
}
ROS_DEFAULT_K = (525.0, 525.0, 319.5, 239.5)
DEPTH_FACTOR = 5000.0


def freiburg_camera(path: Path) -> Optional[str]:
    """'fr1' / 'fr2' / 'fr3' from a folder name such as rgbd_dataset_freiburg1_xyz, or None."""
    m = re.search(r"(?:freiburg|fr)([123])(?![0-9])", Path(path).resolve().name.lower())
    return f"fr{m.group(1)}" if m else None


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """`timestamp filename` lines of rgb.txt / depth.txt -> (timestamps, names)."""
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    stamps, names = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < 2:
            raise DataError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r}")
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise DataError(f"{path}:{lineno}: bad timestamp {parts[0]!r}") from None
        names.append(parts[1])
    return np.array(stamps, dtype=np.float64), names


def associate(a: np.ndarray, b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """Greedy one-to-one association of two timestamp lists (TUM associate.py); sorted by a."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return []
    order = np.argsort(b)
    bs = b[order]
    # candidates: for each a, the b neighbours within max_dt (sorted b makes this a window)
    lo = np.searchsorted(bs, a - max_dt, side="left")
    hi = np.searchsorted(bs, a + max_dt, side="right")
    cand_i = np.repeat(np.arange(len(a)), hi - lo)
    cand_j = np.concatenate([np.arange(l, h) for l, h in zip(lo, hi)]) if len(cand_i) else np.zeros(0, int)
    diff = np.abs(a[cand_i] - bs[cand_j])
    used_a = np.zeros(len(a), bool)
    used_b = np.zeros(len(b), bool)
    pairs = []
    for k in np.argsort(diff, kind="stable"):
        i, j = cand_i[k], cand_j[k]
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            pairs.append((int(i), int(order[j])))
    pairs.sort()
    return pairs


class TUMSequence(FileSequence):
    """A TUM RGB-D sequence folder (see the module docstring).

    Args:
        path: folder holding rgb.txt and depth.txt.
        K: 3x3 intrinsics (default: by Freiburg camera from the folder name).
        max_dt: maximum colour/depth timestamp difference in seconds (TUM: 0.02).
        max_dt_gt: maximum colour/ground-truth timestamp difference in seconds.
        depth_scale: raw depth units per metre (TUM: 5000).
        fill_depth_gaps: fill one-pixel gaps between agreeing depth samples (True, False, "auto": when
            the sequence's depth is such a lattice; `mvss_geo.depth_gaps`).
    """

    def __init__(self, path, K: Optional[np.ndarray] = None, max_dt: float = 0.02, max_dt_gt: float = 0.02,
                 depth_scale: float = DEPTH_FACTOR, fill_depth_gaps: Union[bool, str] = "auto") -> None:
        path = Path(path)
        if not path.is_dir():
            raise DataError(f"{path}: not a folder")
        rgb_t, rgb_n = read_file_list(path / "rgb.txt")
        dep_t, dep_n = read_file_list(path / "depth.txt")
        if len(rgb_t) == 0 or len(dep_t) == 0:
            raise DataError(f"{path}: empty sequence: rgb.txt has {len(rgb_t)} entries, depth.txt {len(dep_t)}")
        pairs = associate(rgb_t, dep_t, max_dt)
        if not pairs:
            raise DataError(f"{path}: no colour/depth pair within {max_dt} s (rgb {rgb_t[0]:.3f}.., "
                            f"depth {dep_t[0]:.3f}..)")
        files = []
        for i, j in pairs:
            c, d = path / rgb_n[i], path / dep_n[j]
            for p in (c, d):
                if not p.is_file():
                    raise DataError(f"{p}: listed in {path / ('rgb.txt' if p == c else 'depth.txt')} but missing")
            files.append(FrameFiles(name=f"{rgb_t[i]:.6f}", number=i, color=c, depth=d))
        stamps = np.array([rgb_t[i] for i, _ in pairs])

        if K is not None:
            K = validate_intrinsics(K, f"{path} K option")
        else:
            cam = freiburg_camera(path)
            if cam is None:
                log.warning("%s: folder name names no Freiburg camera; using the ROS default K %s", path,
                            ROS_DEFAULT_K)
            K = K_from_params(*FREIBURG_K.get(cam, ROS_DEFAULT_K))

        gt = None
        gt_file = path / "groundtruth.txt"
        if gt_file.is_file():
            from mvss_geo.trajectory_io import read_tum

            gt_t, gt_T = read_tum(gt_file, repeats="first")  # TrajectoryError (a DataError) names file and line
            if len(gt_t):
                gt = np.full((len(stamps), 4, 4), np.nan)
                idx = np.clip(np.searchsorted(gt_t, stamps), 1, max(len(gt_t) - 1, 1))
                prev = np.clip(idx - 1, 0, len(gt_t) - 1)
                idx = np.minimum(idx, len(gt_t) - 1)
                best = np.where(np.abs(gt_t[prev] - stamps) <= np.abs(gt_t[idx] - stamps), prev, idx)
                ok = np.abs(gt_t[best] - stamps) <= max_dt_gt
                gt[ok] = gt_T[best[ok]]
                if not ok.any():
                    gt = None
        super().__init__(path=path, files=files, K=K, timestamps=stamps, depth_scale=depth_scale, gt_poses=gt,
                         name=path.name, fill_depth_gaps=fill_depth_gaps)
