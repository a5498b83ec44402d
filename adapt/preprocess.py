"""RGBDFrame -> network input tensors (UCN conventions, REFERENCE.md section 1).

RGB: channels kept in RGB order, divided by 255 and minus the UCN pixel means
(UCN lists them in BGR order as 102.98, 115.95, 122.77; here they are applied
to the matching channels), no std. XYZ: depth in metres back-projected with the
intrinsics *after* the resize (`scale_intrinsics`), invalid depth -> (0, 0, 0).
Depth and labels are resized with nearest neighbour (no mixing across object
edges), colour with area averaging.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import torch

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import backproject
from mvss_geo.resize import resize_nearest, resize_rgbd  # noqa: F401 (resize_nearest: re-exported)

#: UCN pixel means in RGB order, on the 0..1 scale
PIXEL_MEAN_RGB = np.array([122.7717, 115.9465, 102.9801], dtype=np.float32) / 255.0


def resize_frame_arrays(frame: RGBDFrame, size: Optional[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 HxWx3, depth_m float32 HxW, K 3x3) of `frame` resized to `size` = (W, H) (nearest depth)."""
    return resize_rgbd(frame.rgb, frame.depth_m, frame.K, size, depth="nearest")


def arrays_to_tensors(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> dict[str, torch.Tensor]:
    """uint8 RGB + depth + K (same size) -> dict(rgb=3xHxW, xyz=3xHxW, valid=HxW bool)."""
    depth_m = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0).astype(np.float32)
    rgb_f = rgb.astype(np.float32) / 255.0 - PIXEL_MEAN_RGB
    xyz = backproject(depth_m, K)
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb_f.transpose(2, 0, 1))),
        "xyz": torch.from_numpy(np.ascontiguousarray(xyz.transpose(2, 0, 1))),
        "valid": torch.from_numpy(depth_m > 0),
    }


def frame_to_tensors(frame: RGBDFrame, size: Optional[tuple[int, int]] = None) -> dict[str, torch.Tensor]:
    """One frame as network input at `size` = (W, H) (None: the frame's own size).

    Returns dict(rgb=3xHxW float32 (mean-subtracted, /255), xyz=3xHxW float32 metres,
    valid=HxW bool (depth > 0), K=3x3 float64 numpy of the resized image) and, when
    the frame carries labels, labels=HxW int64 (nearest resize).
    """
    rgb, depth, K = resize_frame_arrays(frame, size)
    out: dict = arrays_to_tensors(rgb, depth, K)
    out["K"] = K
    if frame.labels is not None:
        lab = resize_nearest(frame.labels, (rgb.shape[1], rgb.shape[0]))
        out["labels"] = torch.from_numpy(lab.astype(np.int64))
    return out


def frames_to_batch(frames: Sequence[RGBDFrame], size: Optional[tuple[int, int]] = None) -> dict[str, torch.Tensor]:
    """Several frames -> dict(rgb=Bx3xHxW, xyz=Bx3xHxW, valid=BxHxW[, labels=BxHxW]).

    All frames must give the same size (pass `size` when their sizes differ).
    `labels` is present only when every frame has labels.
    """
    items = [frame_to_tensors(f, size) for f in frames]
    shapes = {tuple(it["valid"].shape) for it in items}
    if len(shapes) > 1:
        from mvss_geo.errors import DataError

        raise DataError(f"frames_to_batch: frames have different sizes {sorted(shapes)}; pass size=(W, H)")
    batch = {k: torch.stack([it[k] for it in items]) for k in ("rgb", "xyz", "valid")}
    if all("labels" in it for it in items):
        batch["labels"] = torch.stack([it["labels"] for it in items])
    batch["K"] = [it["K"] for it in items]
    return batch
