"""Microsoft 7-Scenes layout: `frame-NNNNNN.color.{jpg,png}`, `frame-NNNNNN.depth.png` (uint16 mm,
0 and 65535 invalid), `frame-NNNNNN.pose.txt` (4x4 camera-to-world, row-major).

The images may sit in the folder itself or in a `frames/` (or `seq-XX/`) subfolder; K comes from
`camera-intrinsics.txt` or `intrinsics.K.txt` in the image folder or its parent, or from `K=`.
Frame numbers may start anywhere and skip (the tote sample holds every second frame).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional, Union

import numpy as np

from mvss_geo.datasets.base import (FileSequence, FrameFiles, find_K_file, pair_by_number, read_K_txt,
                                    scan_numbered)
from mvss_geo.errors import DataError
from mvss_geo.frame import validate_intrinsics

log = logging.getLogger(__name__)

K_FILE_NAMES = ("camera-intrinsics.txt", "intrinsics.K.txt", "intrinsics.txt")
COLOR_RX = r"frame-(\d+)\.color\.(?:png|jpg|jpeg)"
DEPTH_RX = r"frame-(\d+)\.depth\.png"
#: raw depth values that mean "no measurement" besides 0
INVALID_DEPTH = (65535,)


def find_frame_folder(path: Path) -> Optional[Path]:
    """The folder holding the frame-*.depth.png files: `path`, `path/frames` or a single `path/seq-*`."""
    path = Path(path)
    candidates = [path, path / "frames"] + sorted(path.glob("seq-*"))
    for c in candidates:
        if c.is_dir() and any(c.glob("frame-*.depth.png")):
            return c
    return None


def read_pose_txt(path: Path) -> np.ndarray:
    """4x4 pose from a text file; NaNs when the file is missing, malformed or not finite (7-Scenes marks
    lost tracking with inf)."""
    if not path.is_file():
        return np.full((4, 4), np.nan)
    try:
        T = np.loadtxt(path, dtype=np.float64)
    except ValueError:
        log.warning("%s: unparsable pose, treated as missing", path)
        return np.full((4, 4), np.nan)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        log.warning("%s: pose is not a finite 4x4 matrix, treated as missing", path)
        return np.full((4, 4), np.nan)
    return T


class SevenScenesSequence(FileSequence):
    """A 7-Scenes style folder (see the module docstring).

    Args:
        path: the sequence folder (or its `frames/` subfolder).
        fps: frame rate used for timestamps (timestamp = frame number / fps).
        K: 3x3 intrinsics overriding the intrinsics file.
        depth_scale: raw depth units per metre (1000: millimetres).
        with_poses: read `*.pose.txt` as ground truth (gt_poses is None if no frame has one).
        fill_depth_gaps: fill one-pixel gaps between agreeing depth samples (True, False, "auto": when
            the sequence's depth is such a lattice; `mvss_geo.depth_gaps`).
    """

    def __init__(self, path, fps: float = 30.0, K: Optional[np.ndarray] = None, depth_scale: float = 1000.0,
                 with_poses: bool = True, fill_depth_gaps: Union[bool, str] = "auto") -> None:
        path = Path(path)
        if not path.is_dir():
            raise DataError(f"{path}: not a folder")
        folder = find_frame_folder(path)
        if folder is None:
            raise DataError(f"{path}: no frame-NNNNNN.depth.png files here or in {path / 'frames'} (empty folder?)")
        if fps <= 0:
            raise DataError(f"{path}: fps must be > 0, got {fps}")
        color = scan_numbered(folder, COLOR_RX)
        depth = scan_numbered(folder, DEPTH_RX)
        numbers = pair_by_number(color, depth, folder)
        files = [FrameFiles(name=f"frame-{n:06d}", number=n, color=color[n], depth=depth[n]) for n in numbers]

        if K is not None:
            K = validate_intrinsics(K, f"{path} K option")
        else:
            k_file = find_K_file([folder, folder.parent] if folder != path else [path, path.parent], K_FILE_NAMES)
            if k_file is None:
                raise DataError(f"{path}: no intrinsics: looked for {', '.join(K_FILE_NAMES)} in {folder} and "
                                f"{folder.parent}; pass K= (command line: --intrinsics fx,fy,cx,cy or a JSON file)")
            K = read_K_txt(k_file)

        gt = None
        if with_poses:
            poses = np.stack([read_pose_txt(folder / f"frame-{n:06d}.pose.txt") for n in numbers])
            if np.isfinite(poses).all(axis=(1, 2)).any():
                gt = poses
        super().__init__(path=path, files=files, K=K, timestamps=np.array(numbers, dtype=np.float64) / fps,
                         depth_scale=depth_scale, invalid_depth=INVALID_DEPTH, gt_poses=gt,
                         name=path.name, fill_depth_gaps=fill_depth_gaps)
        self.frame_folder = folder
