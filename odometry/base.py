"""The pose-source interface shared by geometric and learned backends."""
from __future__ import annotations

import functools
import os
import sys
from abc import ABC, abstractmethod
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, Optional

import numpy as np

from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.geometry import pose_difference, se3_inv


@dataclass
class RelativePose:
    """Estimate of T_b_a (maps points of frame a into frame b) for one frame pair.

    Attributes:
        T_b_a: 4x4 relative pose; NaN-filled when `valid` is False and nothing was estimated.
        valid: False when the estimate must not be used (tracking lost, failed check).
        fitness: backend-specific quality in [0, 1] (inlier share), NaN if unknown.
        information: 6x6 information matrix, tangent order [rotation, translation], or None.
        reason: why `valid` is False ("" when valid).
    """

    T_b_a: np.ndarray
    valid: bool = True
    fitness: float = float("nan")
    information: Optional[np.ndarray] = None
    reason: str = ""


@dataclass
class Trajectory:
    """Camera-to-world poses of a sequence, with per-frame reliability.

    Attributes:
        T_world_cam: N x 4 x 4. Frames whose pose could not be estimated keep the
            best available prediction, but are flagged in `valid`/`reasons`: never
            an unflagged identity.
        timestamps: N seconds.
        valid: N bool.
        reasons: N strings, "" for reliable frames.
        frame_names: N names, for reports.
        ms_per_frame: N wall-clock milliseconds spent on each frame.
    """

    T_world_cam: np.ndarray
    timestamps: np.ndarray
    valid: np.ndarray
    reasons: list[str] = field(default_factory=list)
    frame_names: list[str] = field(default_factory=list)
    ms_per_frame: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.T_world_cam)

    def relative(self, a: int, b: int) -> np.ndarray:
        """T_b_a between frames a and b of this trajectory."""
        return se3_inv(self.T_world_cam[b]) @ self.T_world_cam[a]

    @property
    def unreliable(self) -> list[tuple[int, str]]:
        return [(i, r) for i, r in enumerate(self.reasons) if not self.valid[i]]


@contextmanager
def open3d_threads(n: int) -> Iterator[None]:
    """Limit Open3D's CPU thread pool (oneTBB, which OMP_NUM_THREADS does not reach) to `n` threads
    inside the block (n <= 0: leave Open3D's own setting), restoring the previous limit afterwards.

    Why a limit at all: Open3D's parallel reductions (the odometry kernels' normal equations) sum in
    a thread-dependent order; the last-bit differences change which pixel the nearest-pixel lookup
    picks, and on hard pairs the same registration then ends millimetres apart from run to run (a
    tote pair: 4.6 mm). One thread makes every backend return the same trajectory on every run, at
    1/1.5 of the speed on 2 cores.
    """
    o3d = sys.modules.get("open3d")  # only when a backend has imported it: this module stays light
    if n <= 0 or o3d is None:
        yield
        return
    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(int(n))
    try:
        yield
    finally:
        default = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        o3d.utility.set_max_threads(0 if previous >= (default or 1) else previous)


def _with_open3d_threads(method):
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with open3d_threads(self.open3d_threads):
            return method(self, *args, **kwargs)
    wrapper._open3d_threads = True
    return wrapper


class PoseSource(ABC):
    """A backend that estimates camera poses from RGB-D frames.

    Subclasses implement `estimate` (one relative pose) and `track` (a whole
    sequence). Constructed by name through `odometry.registry.create(name, **options)`.

    `open3d_threads` (set it on an instance, or on the class for every backend): Open3D's thread limit
    while the backend's `estimate` / `track` run (see `open3d_threads`). 0 (default) = Open3D's own, every
    core: 1.5x faster on 2 cores (the real-time default), but runs differ slightly; 1 = bit-reproducible.
    """

    name: str = "base"
    open3d_threads: int = 0

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for meth in ("estimate", "track"):
            f = cls.__dict__.get(meth)
            if f is not None and not getattr(f, "__isabstractmethod__", False) and not getattr(f, "_open3d_threads", False):
                setattr(cls, meth, _with_open3d_threads(f))

    @abstractmethod
    def estimate(self, frame_a: RGBDFrame, frame_b: RGBDFrame, init_T_b_a: Optional[np.ndarray] = None) -> RelativePose:
        """Register frame a against frame b: returns T_b_a with validity and quality."""

    @abstractmethod
    def track(self, sequence: RGBDSequence, progress: bool = False) -> Trajectory:
        """Camera-to-world poses of every frame of `sequence`, the first frame at its
        ground-truth pose if present, else at the identity."""

    def estimate_checked(
        self,
        frame_a: RGBDFrame,
        frame_b: RGBDFrame,
        init_T_b_a: Optional[np.ndarray] = None,
        max_translation_m: float = 0.05,
        max_rotation_rad: float = 0.1,
    ) -> RelativePose:
        """Forward-backward consistency check (paper): estimate a->b and b->a, and mark
        the forward estimate invalid when it disagrees with the inverted backward one."""
        fwd = self.estimate(frame_a, frame_b, init_T_b_a)
        init_back = None if init_T_b_a is None else se3_inv(init_T_b_a)
        bwd = self.estimate(frame_b, frame_a, init_back)
        return check_forward_backward(fwd, bwd, max_translation_m, max_rotation_rad)


def check_forward_backward(
    fwd: RelativePose, bwd: RelativePose, max_translation_m: float = 0.05, max_rotation_rad: float = 0.1
) -> RelativePose:
    """Combine a forward (T_b_a) and backward (T_a_b) estimate; invalid when they disagree."""
    if not fwd.valid or not bwd.valid:
        reason = fwd.reason or bwd.reason or "estimate invalid"
        return RelativePose(fwd.T_b_a, False, fwd.fitness, fwd.information, reason)
    dt, dr = pose_difference(fwd.T_b_a, se3_inv(bwd.T_b_a))
    if dt > max_translation_m or dr > max_rotation_rad:
        return RelativePose(
            fwd.T_b_a, False, fwd.fitness, fwd.information,
            f"forward-backward mismatch {dt * 100:.1f} cm / {np.degrees(dr):.1f} deg",
        )
    return fwd
