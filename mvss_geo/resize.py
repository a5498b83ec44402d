"""Resizing RGB-D images together with their intrinsics (pixel-centre convention of
`mvss_geo.geometry.scale_intrinsics`): the one implementation the readers, the networks' input
preparation and the odometry front end share.

Colour is area-averaged when shrinking. Depth is either sampled by nearest neighbour (no mixing
across object edges; labels too) or averaged over the valid pixels of each area ("valid_mean":
0 where fewer than `min_valid` of them are valid).
"""
from __future__ import annotations

import numpy as np

from mvss_geo.geometry import scale_intrinsics

DEPTH_MODES = ("nearest", "valid_mean")


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an HxW(xC) array to `size` = (W, H), any dtype: destination pixel x
    samples source floor((x + 0.5) * W_src / W_dst). Returns `image` itself when the size is unchanged."""
    h0, w0 = image.shape[:2]
    w, h = int(size[0]), int(size[1])
    if (w, h) == (w0, h0):
        return image
    cols = np.minimum(((np.arange(w) + 0.5) * (w0 / w)).astype(np.int64), w0 - 1)
    rows = np.minimum(((np.arange(h) + 0.5) * (h0 / h)).astype(np.int64), h0 - 1)
    return image[rows[:, None], cols[None, :]]


def resize_depth_valid_mean(depth_m: np.ndarray, size: tuple[int, int], min_valid: float = 0.5) -> np.ndarray:
    """Area-resize depth (metres) averaging only valid (> 0) pixels; 0 where fewer than `min_valid` are valid."""
    import cv2

    w, h = int(size[0]), int(size[1])
    if depth_m.shape == (h, w):
        return depth_m.astype(np.float32)
    valid = (depth_m > 0).astype(np.float32)
    s = cv2.resize(depth_m.astype(np.float32) * valid, (w, h), interpolation=cv2.INTER_AREA)
    n = cv2.resize(valid, (w, h), interpolation=cv2.INTER_AREA)
    return np.where(n >= min_valid, s / np.maximum(n, 1e-6), 0).astype(np.float32)


def resize_rgb(rgb: np.ndarray, size: tuple[int, int], upscale: str = "linear") -> np.ndarray:
    """Colour image to `size` = (W, H): area averaging when shrinking, `upscale` ("linear" or "area")
    when enlarging. Returns `rgb` itself when the size is unchanged."""
    import cv2

    w, h = int(size[0]), int(size[1])
    if rgb.shape[:2] == (h, w):
        return rgb
    interp = cv2.INTER_AREA if (w < rgb.shape[1] or upscale == "area") else cv2.INTER_LINEAR
    return cv2.resize(rgb, (w, h), interpolation=interp)


def resize_rgbd(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, size: tuple[int, int] | None,
                depth: str = "nearest", upscale: str = "linear",
                min_valid: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb, depth_m, K) resized to `size` = (W, H) (None or the same size: returned as given).

    depth: "nearest" or "valid_mean" (see the module docstring); upscale: colour interpolation when
    enlarging ("linear" or "area").
    """
    if depth not in DEPTH_MODES:
        raise ValueError(f"depth must be one of {DEPTH_MODES}, got {depth!r}")
    h0, w0 = depth_m.shape[:2]
    if size is None or (int(size[0]), int(size[1])) == (w0, h0):
        return rgb, depth_m, K
    w, h = int(size[0]), int(size[1])
    rgb_out = resize_rgb(rgb, (w, h), upscale)
    depth_out = (resize_nearest(depth_m, (w, h)) if depth == "nearest"
                 else resize_depth_valid_mean(depth_m, (w, h), min_valid))
    return rgb_out, depth_out, scale_intrinsics(K, w / w0, h / h0)
