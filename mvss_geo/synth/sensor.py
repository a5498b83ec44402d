"""Kinect-like sensor model applied to clean renders.

Depth: disparity quantisation, Gaussian noise with sigma = base + k z^2, missing depth at
silhouette edges, at grazing incidence, outside the working range, on very dark surfaces
and on random elliptic patches. Colour: slight Gaussian blur and per-pixel noise. Sizes given at 640x480 are
scaled with the render width.
"""
from __future__ import annotations

import cv2
import numpy as np

from mvss_geo.synth.config import SynthConfig


def _edges_u8(depth_m: np.ndarray, threshold_m: float) -> np.ndarray:
    """H x W uint8, 255 next to a depth discontinuity (either side; OpenCV passes, one per step)."""
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    tol = d * np.float32(0.03)
    tol += np.float32(threshold_m)
    edge = np.zeros(d.shape, dtype=np.uint8)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(0, -1))),
                 ((slice(1, None), slice(None)), (slice(0, -1), slice(None)))):
        if d[a].size == 0:
            continue
        jump = cv2.compare(cv2.absdiff(d[a], d[b]), cv2.min(tol[a], tol[b]), cv2.CMP_GT)
        cv2.bitwise_or(edge[a], jump, dst=edge[a])
        cv2.bitwise_or(edge[b], jump, dst=edge[b])
    return edge


def noise_bank(rng: np.random.Generator, width: int, height: int, channels: int = 0, margin: int = 32) -> np.ndarray:
    """(H + margin) x (W + margin) [x channels] float32 standard normal noise; frames take random windows."""
    shape = (height + margin, width + margin) + ((channels,) if channels else ())
    return rng.standard_normal(shape, dtype=np.float32)


def _window(bank: np.ndarray, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    dy = int(rng.integers(bank.shape[0] - h + 1))
    dx = int(rng.integers(bank.shape[1] - w + 1))
    return bank[dy:dy + h, dx:dx + w]


def sensor_depth(depth_m: np.ndarray, cos_incidence: np.ndarray, reflectance: np.ndarray,
                 config: SynthConfig, rng: np.random.Generator, bank: np.ndarray | None = None) -> np.ndarray:
    """Noisy H x W float32 depth (0 = missing) from clean depth (0 = no hit).

    reflectance: H x W albedo luminance (0..1); blobs of very dark material lose their depth.

    With `bank` (from noise_bank) the Gaussian noise is a random window of it (cheaper than
    drawing H W normals per frame); without, fresh noise is drawn.
    """
    h, w = depth_m.shape
    scale = w / 640.0
    valid = depth_m > 0
    z = depth_m
    if config.disparity_step_px > 0:
        # Kinect-like: disparity d = f b / z in steps of disparity_step_px; f of the 640-wide sensor
        fb_step = np.float32(config.fx * config.baseline_m / config.disparity_step_px)
        with np.errstate(divide="ignore"):
            z = fb_step / np.rint(fb_step / z)  # z = 0 -> inf steps -> 0
    sigma = config.depth_noise_base_m + config.depth_noise_z2 * z * z
    normal = rng.standard_normal((h, w), dtype=np.float32) if bank is None else _window(bank, h, w, rng)
    z = z + sigma * normal
    drop = depth_m > config.range_m[1]
    if config.range_m[0] > 0:  # no depth (0) is below the range too
        drop |= depth_m < config.range_m[0]
    else:
        drop |= ~valid | (depth_m < config.range_m[0])
    if config.edge_dropout > 0:
        # a band of about 3 pixels of the 640-wide sensor: dilated at full size; below half size
        # one pixel is already wider, so fewer of its pixels are dropped
        edge = _edges_u8(depth_m, config.edge_threshold_m)
        p_edge = config.edge_dropout
        if scale >= 0.5:
            edge = cv2.dilate(edge, np.ones((3, 3), np.uint8))
        else:
            p_edge *= min(1.0, 3.0 * scale)
        idx = np.flatnonzero(edge)
        drop.reshape(-1)[idx[rng.random(idx.size, dtype=np.float32) < p_edge]] = True
    if config.grazing_deg < 90:
        drop |= cos_incidence < np.cos(np.radians(config.grazing_deg))
    if config.dark_dropout > 0:  # blobs, not salt and pepper: a smooth random field thresholded
        coarse = rng.random((max(2, h // 12), max(2, w // 12)), dtype=np.float32)
        blobs = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
        drop |= (reflectance < config.dark_threshold) & (blobs > 1.0 - config.dark_dropout)
    n_holes = int(rng.integers(int(config.holes[0]), int(config.holes[1]) + 1))
    if n_holes:
        mask = np.zeros((h, w), dtype=np.uint8)
        for _ in range(n_holes):
            c = (int(rng.integers(w)), int(rng.integers(h)))
            ax = tuple(max(1, int(a * scale)) for a in rng.uniform(*config.hole_size_px, size=2))
            cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        drop |= mask.astype(bool)
    z[drop] = 0.0
    np.maximum(z, 0.0, out=z)
    return z.astype(np.float32, copy=False)


def sensor_colour(rgb: np.ndarray, config: SynthConfig, rng: np.random.Generator,
                  bank: np.ndarray | None = None) -> np.ndarray:
    """H x W x 3 uint8 clean colour -> uint8 with slight blur and Gaussian noise.

    With `bank` (from noise_bank, as int16 of sigma-scaled noise) the noise is a random window
    of it (cheaper than drawing 3 H W normals per frame); without, fresh noise is drawn.
    """
    h, w = rgb.shape[:2]
    img = rgb
    sigma = config.blur_sigma * w / 640.0
    if sigma > 0.2:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if config.color_noise > 0:
        if bank is None:
            noise = np.rint(rng.standard_normal(img.shape, dtype=np.float32) * config.color_noise).astype(np.int16)
        else:
            noise = _window(bank, h, w, rng)
        img = cv2.add(img.astype(np.int16), noise)
        np.clip(img, 0, 255, out=img)
        img = img.astype(np.uint8)
    return img
