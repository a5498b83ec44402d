"""RGB-D frame and sequence types shared by every reader, pose source and trainer."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from mvss_geo.errors import DataError


def validate_intrinsics(K: np.ndarray, source: str = "K") -> np.ndarray:
    """Return K as a float64 3x3 array, or raise DataError naming `source` if it is unusable."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise DataError(f"{source}: intrinsics must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise DataError(f"{source}: intrinsics contain NaN/inf: {K.tolist()}")
    if abs(np.linalg.det(K)) < 1e-12 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{source}: intrinsics are not invertible (fx={K[0, 0]}, fy={K[1, 1]})")
    return K


@dataclass
class RGBDFrame:
    """One registered colour + depth image.

    Attributes:
        rgb: H x W x 3 uint8, RGB order.
        depth_m: H x W float32 depth in metres; invalid pixels are 0.
        K: 3 x 3 float64 pinhole intrinsics of both images.
        timestamp: seconds (or the frame number where the dataset has no clock).
        T_world_cam: optional 4 x 4 camera-to-world ground-truth pose.
        labels: optional H x W int32 instance labels (0 background, 1..N objects, -1 ignore).
        name: a stable frame name (e.g. "frame-000015"), used for output files.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    timestamp: float = 0.0
    T_world_cam: Optional[np.ndarray] = None
    labels: Optional[np.ndarray] = None
    name: str = ""

    def __post_init__(self) -> None:
        where = self.name or "frame"
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise DataError(f"{where}: rgb must be HxWx3 uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.depth_m.shape != self.rgb.shape[:2]:
            raise DataError(
                f"{where}: colour {self.rgb.shape[1]}x{self.rgb.shape[0]} and depth "
                f"{self.depth_m.shape[1] if self.depth_m.ndim == 2 else '?'}x{self.depth_m.shape[0]} differ in size"
            )
        if self.depth_m.dtype != np.float32:
            self.depth_m = self.depth_m.astype(np.float32)
        self.K = validate_intrinsics(self.K, where)
        if self.labels is not None and self.labels.shape != self.depth_m.shape:
            raise DataError(f"{where}: label image {self.labels.shape} differs from depth {self.depth_m.shape}")

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])

    @property
    def valid_depth(self) -> np.ndarray:
        """H x W bool: pixels with a usable depth."""
        return self.depth_m > 0


class RGBDSequence(ABC):
    """An ordered, lazily loaded RGB-D sequence. Subclasses read one dataset layout.

    `len(seq)`, `seq[i]` (an RGBDFrame, loaded on access), iteration, `seq.K`,
    `seq.timestamps` (N,), `seq.frame_names` and `seq.gt_poses` (N x 4 x 4
    camera-to-world, or None where the dataset has no ground truth; rows of
    NaN for frames without a pose).
    """

    #: folder or file the sequence was read from
    path: Path
    name: str = ""

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def load(self, index: int) -> RGBDFrame:
        """Read frame `index` (0-based position in the sequence, not the file number)."""

    @property
    @abstractmethod
    def K(self) -> np.ndarray: ...

    @property
    @abstractmethod
    def timestamps(self) -> np.ndarray: ...

    @property
    def frame_names(self) -> list[str]:
        return [f"{i:06d}" for i in range(len(self))]

    @property
    def gt_poses(self) -> Optional[np.ndarray]:
        return None

    def __getitem__(self, index: int) -> RGBDFrame:
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"frame {index} out of range for {self.name or self.path} with {n} frames")
        return self.load(index)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for i in range(len(self)):
            yield self.load(i)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, frames={len(self)})"


@dataclass
class InMemorySequence(RGBDSequence):
    """A sequence over frames already in memory (tests, synthetic renders, subsets)."""

    frames: list[RGBDFrame] = field(default_factory=list)
    path: Path = Path("<memory>")
    name: str = "memory"

    def __post_init__(self) -> None:
        if not self.frames:
            raise DataError(f"{self.name}: empty sequence")

    def __len__(self) -> int:
        return len(self.frames)

    def load(self, index: int) -> RGBDFrame:
        return self.frames[index]

    @property
    def K(self) -> np.ndarray:
        return self.frames[0].K

    @property
    def timestamps(self) -> np.ndarray:
        return np.array([f.timestamp for f in self.frames], dtype=np.float64)

    @property
    def frame_names(self) -> list[str]:
        return [f.name or f"{i:06d}" for i, f in enumerate(self.frames)]

    @property
    def gt_poses(self) -> Optional[np.ndarray]:
        if any(f.T_world_cam is None for f in self.frames):
            return None
        return np.stack([f.T_world_cam for f in self.frames])
