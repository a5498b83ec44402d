"""A plain folder of numbered colour/depth images, e.g. `000000-color.png` + `000000-depth.png`
(the UCN demo layout). Also accepted: `_` or `.` instead of `-`, `rgb`/`image` instead of
`color`, and the subfolder form `color/NNNNNN.png` (or `rgb/`) + `depth/NNNNNN.png`. Optional
instance labels `NNNNNN-label.png` (or `label/NNNNNN.png`).

K and the depth scale come from the options, else from `camera_params.json` (`fx`, `fy`,
`x_offset` = cx, `y_offset` = cy, optional `depth_scale` or `factor_depth`), else from
`intrinsics.K.txt` / `camera-intrinsics.txt`. Depth defaults to millimetres (scale 1000).
Frames carry no clock: timestamps are frame number / fps.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Optional, Union

import numpy as np

from mvss_geo.datasets.base import (FileSequence, FrameFiles, K_from_params, find_K_file, pair_by_number,
                                    read_K_txt, scan_numbered)
from mvss_geo.errors import DataError
from mvss_geo.frame import validate_intrinsics

log = logging.getLogger(__name__)

_SEP = r"[-_.]"
_EXT = r"(?:png|jpg|jpeg)"
#: (colour regex, depth regex, label regex, subfolder) tried in order; group 1 is the frame number
PATTERNS = [
    (rf"(\d+){_SEP}(?:color|colour|rgb|image)\.{_EXT}", rf"(\d+){_SEP}depth\.png",
     rf"(\d+){_SEP}(?:label|labels|mask)\.png", None),
    (rf"(?:color|colour|rgb|image){_SEP}(\d+)\.{_EXT}", rf"depth{_SEP}(\d+)\.png",
     rf"(?:label|labels|mask){_SEP}(\d+)\.png", None),
]
SUBFOLDERS = [("color", "depth", "label"), ("rgb", "depth", "label"), ("image", "depth", "label")]
K_FILE_NAMES = ("intrinsics.K.txt", "camera-intrinsics.txt", "intrinsics.txt")


def find_folder_frames(path: Path) -> Optional[tuple[dict, dict, dict]]:
    """(colour, depth, label) number->path maps for the first naming pattern that matches, or None."""
    for crx, drx, lrx, _ in PATTERNS:
        color = scan_numbered(path, crx)
        depth = scan_numbered(path, drx)
        if color or depth:
            return color, depth, scan_numbered(path, lrx)
    for cdir, ddir, ldir in SUBFOLDERS:
        if (path / cdir).is_dir() and (path / ddir).is_dir():
            rx = rf"(\d+)\.{_EXT}"
            color = scan_numbered(path / cdir, rx)
            depth = scan_numbered(path / ddir, r"(\d+)\.png")
            if color or depth:
                return color, depth, scan_numbered(path / ldir, r"(\d+)\.png")
    return None


def read_camera_params(path: Path) -> tuple[np.ndarray, Optional[float]]:
    """K and optional depth scale from a UCN-style camera_params.json."""
    try:
        params = json.loads(path.read_text())
        K = K_from_params(float(params["fx"]), float(params["fy"]), float(params["x_offset"]),
                          float(params["y_offset"]))
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable camera parameters: {exc}") from None
    except KeyError as exc:
        raise DataError(f"{path}: camera parameters lack key {exc} (need fx, fy, x_offset, y_offset)") from None
    except TypeError:
        raise DataError(f"{path}: camera parameters must be a JSON object with fx, fy, x_offset, y_offset") from None
    scale = params.get("depth_scale", params.get("factor_depth"))
    return validate_intrinsics(K, str(path)), None if scale is None else float(scale)


class FolderSequence(FileSequence):
    """Numbered colour/depth images in one folder (see the module docstring).

    Args:
        path: the folder.
        K: 3x3 intrinsics (else camera_params.json or an intrinsics text file).
        depth_scale: raw depth units per metre (else camera_params.json, else 1000).
        fps: timestamps are frame number / fps.
        with_labels: attach label images where present.
        fill_depth_gaps: fill one-pixel gaps between agreeing depth samples (True, False, "auto": when
            the sequence's depth is such a lattice; `mvss_geo.depth_gaps`).
    """

    def __init__(self, path, K: Optional[np.ndarray] = None, depth_scale: Optional[float] = None,
                 fps: float = 30.0, with_labels: bool = True, fill_depth_gaps: Union[bool, str] = "auto") -> None:
        path = Path(path)
        if not path.is_dir():
            raise DataError(f"{path}: not a folder")
        found = find_folder_frames(path)
        if found is None:
            raise DataError(f"{path}: no numbered colour/depth images (e.g. 000000-color.png + 000000-depth.png, "
                            f"or color/000000.png + depth/000000.png)")
        color, depth, labels = found
        numbers = pair_by_number(color, depth, path)
        if not with_labels:
            labels = {}
        width = max(6, len(str(numbers[-1])))
        files = [FrameFiles(name=f"{n:0{width}d}", number=n, color=color[n], depth=depth[n], label=labels.get(n))
                 for n in numbers]
        params_file = path / "camera_params.json"
        file_K, file_scale = read_camera_params(params_file) if params_file.is_file() else (None, None)
        if K is not None:
            K = validate_intrinsics(K, f"{path} K option")
        elif file_K is not None:
            K = file_K
        else:
            k_file = find_K_file([path, path.parent], K_FILE_NAMES)
            if k_file is None:
                raise DataError(f"{path}: no intrinsics: pass K= (command line: --intrinsics fx,fy,cx,cy or a "
                                f"JSON file) or add camera_params.json (fx, fy, x_offset, y_offset) "
                                f"or one of {', '.join(K_FILE_NAMES)}")
            K = read_K_txt(k_file)
        if depth_scale is None:
            depth_scale = file_scale if file_scale is not None else 1000.0
        if fps <= 0:
            raise DataError(f"{path}: fps must be > 0, got {fps}")
        super().__init__(path=path, files=files, K=K, timestamps=np.array(numbers, dtype=np.float64) / fps,
                         depth_scale=depth_scale, name=path.name, fill_depth_gaps=fill_depth_gaps)
