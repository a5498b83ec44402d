"""Small real inputs for the odometry tests: a few 7-Scenes frames, shrunk so that tests stay fast."""
from __future__ import annotations

import numpy as np

from mvss_geo.frame import InMemorySequence, RGBDFrame
from odometry.prep import downsample_frame


def small_frame(seq, index: int, factor: int = 2, **override) -> RGBDFrame:
    """Frame `index` of `seq` shrunk by `factor` (K moved with the pixels)."""
    f = seq[index]
    rgb, depth, K = downsample_frame(f.rgb, f.depth_m, f.K, factor)
    kw = dict(rgb=rgb, depth_m=depth, K=K, timestamp=f.timestamp, T_world_cam=f.T_world_cam, name=f.name)
    kw.update(override)
    return RGBDFrame(**kw)


def small_sequence(seq, indices, factor: int = 4, name: str = "7scenes-small") -> InMemorySequence:
    return InMemorySequence(frames=[small_frame(seq, i, factor) for i in indices], name=name)


def gt_relative(seq, a: int, b: int) -> np.ndarray:
    """T_b_a from the ground truth (rotation re-orthonormalised: 7-Scenes stores few digits)."""
    from odometry.tracking import orthonormalize

    gt = seq.gt_poses
    return orthonormalize(np.linalg.inv(gt[b]) @ gt[a])
