"""Dataset readers and `open_sequence`, which picks the reader from what is on disk.

    from mvss_geo.datasets import open_sequence
    seq = open_sequence("../shared/data/7scenes-redkitchen")      # -> SevenScenesSequence
    frame = seq[0]                                                 # loaded now

Layouts: "tum", "graspnet", "7scenes", "folder" (see each module's docstring).
"""
from __future__ import annotations

import inspect
from pathlib import Path
from typing import Callable, Optional, Union

from mvss_geo.datasets.base import FileSequence, SubsetSequence
from mvss_geo.datasets.folder import FolderSequence, find_folder_frames
from mvss_geo.datasets.graspnet import CAMERAS, GraspNetSequence
from mvss_geo.datasets.sevenscenes import SevenScenesSequence, find_frame_folder
from mvss_geo.datasets.tum import TUMSequence
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDSequence

#: layout name -> reader class
LAYOUTS: dict[str, type[RGBDSequence]] = {
    "tum": TUMSequence,
    "graspnet": GraspNetSequence,
    "7scenes": SevenScenesSequence,
    "folder": FolderSequence,
}


def _is_tum(p: Path) -> bool:
    return (p / "rgb.txt").is_file() and (p / "depth.txt").is_file()


def _is_graspnet(p: Path) -> bool:
    if (p / "rgb").is_dir() and (p / "depth").is_dir() and (p / "camK.npy").is_file():
        return True
    if any((p / c / "camK.npy").is_file() or (p / c / "rgb").is_dir() for c in CAMERAS):
        return True
    return (p / "scenes").is_dir() or (p.name == "scenes" and any(p.glob("scene_*")))


def _is_7scenes(p: Path) -> bool:
    return find_frame_folder(p) is not None


def _is_folder(p: Path) -> bool:
    return find_folder_frames(p) is not None


#: (layout, test, what the test looks for), in detection order
DETECTORS: list[tuple[str, Callable[[Path], bool], str]] = [
    ("tum", _is_tum, "rgb.txt + depth.txt (TUM RGB-D)"),
    ("graspnet", _is_graspnet, "scenes/, kinect/ or realsense/, or rgb/ + depth/ + camK.npy (GraspNet-1Billion)"),
    ("7scenes", _is_7scenes, "frame-NNNNNN.depth.png here or in frames/ (7-Scenes)"),
    ("folder", _is_folder, "NNNNNN-color.png + NNNNNN-depth.png, or color/ + depth/ (plain folder)"),
]


_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _colour_only(p: Path) -> Optional[tuple[str, int]]:
    """(first colour image, how many) in `p` or its color/, rgb/, image/, frames/ subfolder when none
    of these folders holds a depth image, else None."""
    folders = [p] + [p / s for s in ("color", "colour", "rgb", "image", "frames", "depth") if (p / s).is_dir()]
    colour: list[str] = []
    for folder in folders:
        for f in folder.iterdir():
            if f.suffix.lower() not in _IMAGE_SUFFIXES:
                continue
            name = f.name.lower()
            if "depth" in name or folder.name == "depth":
                return None
            if folder != p or any(k in name for k in ("color", "colour", "rgb", "image")):
                colour.append(str(f.relative_to(p)))
    return (min(colour), len(colour)) if colour else None


def detect_layout(path: Union[str, Path]) -> str:
    """Name of the layout of `path`; DataError listing what was looked for when none fits."""
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: no such file or folder")
    if not p.is_dir():
        raise DataError(f"{p}: a sequence is a folder, this is a file")
    for name, test, _ in DETECTORS:
        if test(p):
            return name
    colour = _colour_only(p)
    if colour is not None:
        first, n = colour
        raise DataError(f"{p}: no depth images: {n} colour image(s) ({first}{', ...' if n > 1 else ''}) and no depth "
                        f"image (e.g. NNNNNN-depth.png, depth/NNNNNN.png, frame-NNNNNN.depth.png)")
    looked = "\n  ".join(f"{name}: {what}" for name, _, what in DETECTORS)
    raise DataError(f"{p}: no known RGB-D layout; looked for\n  {looked}")


def open_sequence(path: Union[str, Path], layout: str = "auto", **options) -> RGBDSequence:
    """Open an RGB-D sequence.

    Args:
        path: the sequence folder.
        layout: "auto" (detect) or one of LAYOUTS.
        **options: passed to the reader (e.g. `K=`, `fps=`, `depth_scale=`, GraspNet `scene=`,
            `camera=`, `eval_crop=`); an option the reader does not take is a ConfigError.
    Returns:
        a lazily loaded RGBDSequence.
    """
    if layout == "auto":
        layout = detect_layout(path)
    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose auto or one of {', '.join(LAYOUTS)}")
    cls = LAYOUTS[layout]
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "path"}
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise ConfigError(f"{path}: layout {layout!r} takes no option(s) {', '.join(unknown)}; "
                          f"it takes {', '.join(sorted(accepted))}")
    return cls(path, **options)


__all__ = ["open_sequence", "detect_layout", "LAYOUTS", "FileSequence", "SubsetSequence", "FolderSequence",
           "GraspNetSequence", "SevenScenesSequence", "TUMSequence"]
