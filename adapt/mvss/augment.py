"""Colour augmentation of the video's views in a training step.

The pseudo-labels, the association and the reprojection read depth and poses only, so the colour of a
view can change freely between steps: a view is seen under a new colour draw every time it is trained
on. Each view's draw depends on (seed, step, sequence, frame) alone, not on its place in the batch, so a
data-parallel run draws the same colours as one process.
"""
from __future__ import annotations

import torch

from adapt.preprocess import PIXEL_MEAN_RGB


def view_generator(seed: int, step: int, key: tuple[int, int]) -> torch.Generator:
    """The generator of the colour draw of view `key` = (sequence, frame) in step `step`."""
    s = ((int(seed) * 1_000_003 + int(step)) * 10_007 + int(key[0])) * 100_003 + int(key[1])
    return torch.Generator().manual_seed((s + 0x5EED) % (2**63 - 1))


def jitter_colour(rgb: torch.Tensor, gen: torch.Generator, strength: float) -> torch.Tensor:
    """One network-input colour image (3xHxW, mean-subtracted) with a random channel order, brightness,
    contrast and per-channel gain: `strength` 1 draws brightness and contrast within +-40 %, gains within
    +-20 % and a channel permutation in half of the draws."""
    mean_rgb = torch.from_numpy(PIXEL_MEAN_RGB).view(3, 1, 1)
    x = rgb + mean_rgb
    u = torch.rand(8, generator=gen)
    if u[0] < 0.5 * strength:
        x = x[torch.randperm(3, generator=gen)]
    bright = 1.0 + 0.4 * strength * (2 * u[1] - 1)
    contrast = 1.0 + 0.4 * strength * (2 * u[2] - 1)
    gain = 1.0 + 0.2 * strength * (2 * u[3:6] - 1)
    mean = x.mean()
    x = ((x - mean) * contrast + mean) * bright * gain.view(3, 1, 1)
    return x.clamp(0.0, 1.0) - mean_rgb


def augment_views(rgb: torch.Tensor, keys: list[tuple[int, int]], seed: int, step: int,
                  strength: float) -> torch.Tensor:
    """The batch `rgb` (Bx3xHxW, view `keys[b]` in row b) with every view's colour drawn anew."""
    if strength <= 0:
        return rgb
    return torch.stack([jitter_colour(rgb[b], view_generator(seed, step, k), strength) for b, k in enumerate(keys)])
