"""Network-size views of the frames an adaptation trains on, prepared once per run.

A view holds what every step needs of a frame: the network input (colour, points), the valid-depth
mask, depth and intrinsics at the network size (for reprojection), the height of every pixel above
the view's dominant plane (RANSAC, for the background terms) and the ground-truth labels when the
frame has them (only the diagnostic "oracle" pseudo-labels read them).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from adapt.mvss.pseudo import plane_height
from adapt.preprocess import frame_to_tensors
from mvss_geo.frame import RGBDSequence


@dataclass
class View:
    rgb: torch.Tensor                 # 3xHxW network colour
    xyz: torch.Tensor                 # 3xHxW points (camera frame, metres)
    valid: torch.Tensor               # HxW bool, depth > 0
    depth: np.ndarray                 # HxW float32 metres (0 = none)
    K: np.ndarray                     # 3x3 at the network size
    height: Optional[np.ndarray]      # HxW signed height above the dominant plane (NaN without depth), or None
    labels: Optional[np.ndarray]      # HxW ground truth (int64) when the frame has labels


def prepare_views(sequence: RGBDSequence, seq_index: int, indices: Sequence[int], size: tuple[int, int],
                  seed: int = 0, progress: bool = False) -> dict[tuple[int, int], View]:
    """{(seq_index, frame index): View} of the given frames at the network size (W, H)."""
    it = indices
    if progress:
        from tqdm import tqdm

        it = tqdm(indices, desc=f"prepare {sequence.name or seq_index}", unit="frame", leave=False)
    out = {}
    for i in it:
        x = frame_to_tensors(sequence[i], size)
        depth = x["xyz"][2].numpy().copy()
        height = plane_height(depth, x["K"], seed=(seed * 1_000_003 + seq_index * 10_007 + i) % 2**31)
        out[(seq_index, i)] = View(x["rgb"], x["xyz"], x["valid"], depth, x["K"], height,
                                   x["labels"].numpy() if "labels" in x else None)
    return out
