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

import cv2
import numpy as np
import torch

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import backproject, scale_intrinsics

#: UCN pixel means in RGB order, on the 0..1 scale
PIXEL_MEAN_RGB = np.array([122.7717, 115.9465, 102.9801], dtype=np.float32) / 255.0


def resize_frame_arrays(frame: RGBDFrame, size: Optional[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 HxWx3, depth_m float32 HxW, K 3x3) of `frame` resized to `size` = (W, H)."""
    if size is None or (int(size[0]), int(size[1])) == (frame.width, frame.height):
        return frame.rgb, frame.depth_m, frame.K
    w, h = int(size[0]), int(size[1])
    rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA if w < frame.width else cv2.INTER_LINEAR)
    depth = resize_nearest(frame.depth_m, (w, h))
    K = scale_intrinsics(frame.K, w / frame.width, h / frame.height)
    return rgb, depth, K


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an HxW array to `size` = (W, H), sampling at pixel centres.

    Works for any dtype (labels int32, depth float32) and agrees with
    `scale_intrinsics`' pixel-centre convention.
    """
    h0, w0 = image.shape[:2]
    w, h = int(size[0]), int(size[1])
    if (w, h) == (w0, h0):
        return image
    cols = np.minimum(((np.arange(w) + 0.5) * (w0 / w)).astype(np.int64), w0 - 1)
    rows = np.minimum(((np.arange(h) + 0.5) * (h0 / h)).astype(np.int64), h0 - 1)
    return image[rows[:, None], cols[None, :]]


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


def unnormalize_rgb(rgb: torch.Tensor) -> np.ndarray:
    """3xHxW network RGB back to HxWx3 uint8 (for overlays and debugging)."""
    arr = rgb.detach().cpu().numpy().transpose(1, 2, 0) + PIXEL_MEAN_RGB
    return np.clip(arr * 255.0 + 0.5, 0, 255).astype(np.uint8)
