"""Pieces shared by the file-based readers: image/intrinsics loading with clear errors, and a
lazily loaded sequence over a list of (colour, depth[, label]) files."""
from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence, Union

import numpy as np

from mvss_geo.depth_gaps import LATTICE_SHARE, fill_gaps, gap_share
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDFrame, RGBDSequence, validate_intrinsics

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ images
def _imread(path: Path):
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    # cv2.imread cannot open non-ASCII paths on every platform; decoding the bytes always works.
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise DataError(f"{path}: unreadable image (empty, truncated or not an image)")
    return img


def read_color(path: Path) -> np.ndarray:
    """Colour image -> H x W x 3 uint8 RGB. Grey images are replicated, alpha dropped, 16-bit scaled."""
    img = _imread(path)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: colour image must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return np.ascontiguousarray(img[..., 2::-1])  # BGR(A) -> RGB
    raise DataError(f"{path}: colour image has unexpected shape {img.shape}")


def read_depth(path: Path, depth_scale: float, invalid_values: Sequence[int] = ()) -> np.ndarray:
    """16-bit depth PNG -> H x W float32 metres (raw / depth_scale); 0 and `invalid_values` become 0."""
    raw = _imread(path)
    if raw.ndim != 2:
        raise DataError(f"{path}: depth image must have one channel, got shape {raw.shape}")
    if raw.dtype != np.uint16:
        raise DataError(f"{path}: depth image must be 16-bit (uint16), got {raw.dtype}")
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    for bad in invalid_values:
        depth[raw == bad] = 0.0
    return depth


def read_labels(path: Path) -> np.ndarray:
    """Instance label PNG (8 or 16 bit, one channel; 0 background) -> H x W int32."""
    img = _imread(path)
    if img.ndim == 3:
        if np.all(img[..., :1] == img[..., 1:3]):
            img = img[..., 0]
        else:
            raise DataError(f"{path}: label image must have one channel, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise DataError(f"{path}: label image must be 8- or 16-bit, got {img.dtype}")
    return img.astype(np.int32)


# -------------------------------------------------------------- intrinsics
def read_K_txt(path: Path) -> np.ndarray:
    """3x3 K from a text file of 3 rows (or 9 numbers / fx fy cx cy on one line)."""
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=1).ravel()
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: cannot read intrinsics: {exc}") from None
    if vals.size == 9:
        K = vals.reshape(3, 3)
    elif vals.size == 4:
        K = np.array([[vals[0], 0, vals[2]], [0, vals[1], vals[3]], [0, 0, 1.0]])
    else:
        raise DataError(f"{path}: intrinsics must hold 9 numbers (3x3 K) or 4 (fx fy cx cy), got {vals.size}")
    return validate_intrinsics(K, str(path))


def K_from_params(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def find_K_file(folders: Iterable[Path], names: Sequence[str]) -> Optional[Path]:
    """First existing `folder/name`, folders in order, names in order."""
    for folder in folders:
        for name in names:
            p = Path(folder) / name
            if p.is_file():
                return p
    return None


# -------------------------------------------------------------- sequences
@dataclass
class FrameFiles:
    """Files of one frame. `number` is the dataset's frame number (not the position)."""

    name: str
    number: int
    color: Path
    depth: Path
    label: Optional[Path] = None


def pair_by_number(color: dict[int, Path], depth: dict[int, Path], folder: Path) -> list[int]:
    """Sorted frame numbers present in both maps; a colour without depth (or vice versa) is an error."""
    if not color and not depth:
        raise DataError(f"{folder}: no frames found")
    if not depth:
        example = next(iter(sorted(color.items())))[1]
        raise DataError(f"{folder}: no depth images ({len(color)} colour images such as {example.name}, no depth "
                        f"partner for any); an RGB-D sequence needs a 16-bit depth PNG per frame")
    if not color:
        example = next(iter(sorted(depth.items())))[1]
        raise DataError(f"{folder}: no colour images ({len(depth)} depth images such as {example.name}, no colour "
                        f"partner for any)")
    for num, p in sorted(color.items()):
        if num not in depth:
            raise DataError(f"{p}: colour image has no depth partner in {p.parent}")
    for num, p in sorted(depth.items()):
        if num not in color:
            raise DataError(f"{p}: depth image has no colour partner in {p.parent}")
    return sorted(color)


def scan_numbered(folder: Path, pattern: str) -> dict[int, Path]:
    """Files of `folder` whose name matches regex `pattern` (group 1 = frame number) -> {number: path}."""
    rx = re.compile(pattern)
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        m = rx.fullmatch(p.name)
        if m:
            num = int(m.group(1))
            if num in out:
                raise DataError(f"{folder}: frame {num} appears twice ({out[num].name}, {p.name})")
            out[num] = p
    return out


class FileSequence(RGBDSequence):
    """Lazily loaded sequence over FrameFiles; each reader only finds the files and metadata.

    Args:
        path: folder the sequence was read from.
        files: one FrameFiles per frame, in order.
        K: 3x3 intrinsics of the stored images.
        timestamps: (N,) seconds.
        depth_scale: raw depth units per metre (1000 for millimetres, 5000 for TUM).
        invalid_depth: raw values besides 0 that mean "no depth" (7-Scenes: 65535).
        gt_poses: N x 4 x 4 camera-to-world (NaN rows where missing), or None.
        transform: optional f(rgb, depth, labels, K, files) -> (rgb, depth, labels, K) applied after
            loading (crops/resizes); `K` of the sequence is then the transformed one.
        fill_depth_gaps: fill one-pixel gaps between agreeing depth samples (`mvss_geo.depth_gaps`):
            True, False, or "auto": for every frame when the sequence's depth is such a lattice (the
            median gap share of its first, middle and last frames above `LATTICE_SHARE`).
    """

    def __init__(
        self,
        path: Path,
        files: list[FrameFiles],
        K: np.ndarray,
        timestamps: np.ndarray,
        depth_scale: float,
        invalid_depth: Sequence[int] = (),
        gt_poses: Optional[np.ndarray] = None,
        name: str = "",
        transform: Optional[Callable] = None,
        K_out: Optional[np.ndarray] = None,
        fill_depth_gaps: Union[bool, str] = "auto",
    ) -> None:
        self.path = Path(path)
        self.name = name or self.path.name
        if not files:
            raise DataError(f"{self.path}: empty sequence (no frames)")
        if depth_scale <= 0:
            raise DataError(f"{self.path}: depth_scale must be > 0, got {depth_scale}")
        self.files = files
        self._K_file = validate_intrinsics(K, f"{self.path} intrinsics")
        self._K = self._K_file if K_out is None else validate_intrinsics(K_out, f"{self.path} intrinsics")
        self._timestamps = np.asarray(timestamps, dtype=np.float64)
        self.depth_scale = float(depth_scale)
        self.invalid_depth = tuple(invalid_depth)
        self._gt = gt_poses
        self._transform = transform
        if len(self._timestamps) != len(files):
            raise DataError(f"{self.path}: {len(self._timestamps)} timestamps for {len(files)} frames")
        if fill_depth_gaps not in (True, False, "auto"):
            raise ConfigError(f"{self.path}: fill_depth_gaps must be True, False or 'auto', got {fill_depth_gaps!r}")
        self._fill_gaps: Optional[bool] = None if fill_depth_gaps == "auto" else bool(fill_depth_gaps)

    def __len__(self) -> int:
        return len(self.files)

    @property
    def K(self) -> np.ndarray:
        return self._K

    @property
    def timestamps(self) -> np.ndarray:
        return self._timestamps

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.files]

    @property
    def frame_numbers(self) -> np.ndarray:
        """(N,) the dataset's own frame numbers (may start anywhere and skip)."""
        return np.array([f.number for f in self.files], dtype=np.int64)

    @property
    def gt_poses(self) -> Optional[np.ndarray]:
        return self._gt

    @property
    def fills_depth_gaps(self) -> bool:
        """Whether one-pixel depth gaps are filled on loading ("auto": decided on three frames, once)."""
        if self._fill_gaps is None:
            n = len(self.files)
            shares = []
            for i in sorted({0, n // 2, n - 1}):
                try:
                    shares.append(gap_share(read_depth(self.files[i].depth, self.depth_scale, self.invalid_depth)))
                except DataError:          # reported when that frame is loaded, not when another one is
                    continue
            share = float(np.median(shares)) if shares else 0.0
            self._fill_gaps = share > LATTICE_SHARE
            if self._fill_gaps:
                log.info("%s: %.0f %% of the depth pixels are one-pixel gaps between depth samples (registered "
                         "depth left unfilled); filling them in every frame (fill_depth_gaps=False or "
                         "--depth-as-stored keeps them)", self.path, 100 * share)
        return self._fill_gaps

    def load(self, index: int) -> RGBDFrame:
        f = self.files[index]
        rgb = read_color(f.color)
        depth = read_depth(f.depth, self.depth_scale, self.invalid_depth)
        if self.fills_depth_gaps:
            depth = fill_gaps(depth)
        if depth.shape != rgb.shape[:2]:
            raise DataError(
                f"{f.depth}: depth is {depth.shape[1]}x{depth.shape[0]} but colour {f.color.name} is "
                f"{rgb.shape[1]}x{rgb.shape[0]}"
            )
        labels = None
        if f.label is not None:
            labels = read_labels(f.label)
            if labels.shape != depth.shape:
                raise DataError(f"{f.label}: labels are {labels.shape[1]}x{labels.shape[0]}, "
                                f"depth is {depth.shape[1]}x{depth.shape[0]}")
        K = self._K_file
        if self._transform is not None:
            rgb, depth, labels, K = self._transform(rgb, depth, labels, K, f)
        pose = None
        if self._gt is not None and np.all(np.isfinite(self._gt[index])):
            pose = self._gt[index]
        return RGBDFrame(rgb=rgb, depth_m=depth, K=K, timestamp=float(self._timestamps[index]),
                         T_world_cam=pose, labels=labels, name=f.name)


class SubsetSequence(RGBDSequence):
    """A view on some frames of another sequence (e.g. `SubsetSequence(seq, range(0, 300, 2))`)."""

    def __init__(self, base: RGBDSequence, indices: Iterable[int]) -> None:
        self.base = base
        n = len(base)
        self.indices = [i + n if i < 0 else i for i in indices]
        if not self.indices:
            raise DataError(f"{base.path}: empty subset")
        bad = [i for i in self.indices if not 0 <= i < n]
        if bad:
            raise DataError(f"{base.path}: subset indices {bad[:5]} out of range for {n} frames")
        self.path = base.path
        self.name = base.name

    def __len__(self) -> int:
        return len(self.indices)

    def load(self, index: int) -> RGBDFrame:
        return self.base.load(self.indices[index])

    @property
    def K(self) -> np.ndarray:
        return self.base.K

    @property
    def timestamps(self) -> np.ndarray:
        return self.base.timestamps[self.indices]

    @property
    def frame_names(self) -> list[str]:
        names = self.base.frame_names
        return [names[i] for i in self.indices]

    @property
    def gt_poses(self) -> Optional[np.ndarray]:
        gt = self.base.gt_poses
        return None if gt is None else gt[self.indices]

    @property
    def fills_depth_gaps(self) -> bool:
        return bool(getattr(self.base, "fills_depth_gaps", False))
