"""RGB-D frames -> network tensors at the pose-network resolution, and training pairs.

Resizing follows the pixels: colour by area averaging, depth as the mean of the
valid depth pixels of each area (0 where fewer than half are valid), K by
`mvss_geo.geometry.scale_intrinsics`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from adapt.pose.config import DEFAULT_SIZE
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.resize import resize_rgbd



@dataclass
class PoseNetFrame:
    """One frame at the network size: rgb [3 x H x W] uint8, depth [1 x H x W] float32 metres, K 3x3 float32."""

    rgb: torch.Tensor
    depth: torch.Tensor
    K: torch.Tensor

    def rgb_float(self) -> torch.Tensor:
        return self.rgb.float() / 255.0


def prepare_frame(frame: RGBDFrame, size: tuple[int, int] = DEFAULT_SIZE) -> PoseNetFrame:
    """Resize an RGBDFrame to `size` = (width, height) (mvss_geo.resize: area colour, valid-mean depth)
    and convert it to tensors."""
    rgb, depth, K = resize_rgbd(frame.rgb, frame.depth_m, frame.K, size, depth="valid_mean", upscale="area")
    return PoseNetFrame(
        rgb=torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
        depth=torch.from_numpy(np.asarray(depth, dtype=np.float32))[None],
        K=torch.from_numpy(K.astype(np.float32)),
    )


def pair_batch(pairs: Sequence[tuple[PoseNetFrame, PoseNetFrame]]) -> dict[str, torch.Tensor]:
    """Stack (target, reference) pairs into the tensors `losses.pose_loss` takes.

    Returns: {"target": [B x 3 x H x W] float in [0, 1], "ref": the same, "depth_t": [B x 1 x H x W],
    "depth_r": the reference's, "K": [B x 3 x 3]} (K of the target; both frames of a pair share the camera).
    """
    return {
        "target": torch.stack([t.rgb_float() for t, _ in pairs]),
        "ref": torch.stack([r.rgb_float() for _, r in pairs]),
        "depth_t": torch.stack([t.depth for t, _ in pairs]),
        "depth_r": torch.stack([r.depth for _, r in pairs]),
        "K": torch.stack([t.K for t, _ in pairs]),
    }


def frame_pair_batch(
    pairs: Sequence[tuple[RGBDFrame, RGBDFrame]], size: tuple[int, int] = DEFAULT_SIZE
) -> dict[str, torch.Tensor]:
    """`pair_batch` straight from (target, reference) RGBDFrames (any resolution)."""
    return pair_batch([(prepare_frame(t, size), prepare_frame(r, size)) for t, r in pairs])


class FrameCache:
    """Prepared frames of several sequences, loaded once (uint8 colour keeps 300 frames at 320x240 ~ 160 MB)."""

    def __init__(self, sequences: Sequence[RGBDSequence], size: tuple[int, int] = DEFAULT_SIZE,
                 max_frames: int | None = None) -> None:
        self.size = size
        self.frames: list[list[PoseNetFrame]] = []
        for seq in sequences:
            n = len(seq) if max_frames is None else min(len(seq), max_frames)
            self.frames.append([prepare_frame(seq[i], size) for i in range(n)])

    def pairs(self, min_gap: int, max_gap: int) -> list[tuple[int, int, int]]:
        """Every (sequence, target, reference) with 1 <= min_gap <= |target - reference| <= max_gap, both orders."""
        out = []
        for s, frames in enumerate(self.frames):
            n = len(frames)
            for i in range(n):
                for g in range(min_gap, max_gap + 1):
                    if i + g < n:
                        out.append((s, i, i + g))
                        out.append((s, i + g, i))
        return out

    def batch(self, items: Sequence[tuple[int, int, int]]) -> dict[str, torch.Tensor]:
        return pair_batch([(self.frames[s][t], self.frames[s][r]) for s, t, r in items])
