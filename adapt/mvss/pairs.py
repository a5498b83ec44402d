"""Frame-pair sampling of the online MVSS pass (paper section IV-A).

Each step takes a reference frame r and a target frame t = r + gap. One pass
visits r = 0, stride, 2 * stride, ... in order, so each pair is seen once; with
the paper's stride 1 a 256-frame video gives 256 - gap pairs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from mvss_geo.errors import ConfigError


@dataclass(frozen=True)
class FramePair:
    """One step's input: sequence number (in the list given to the trainer) and two frame indices."""

    sequence: int
    r: int
    t: int


def sample_pairs(n_frames: int, gap: int = 10, stride: int = 1, max_pairs: Optional[int] = None) -> list[tuple[int, int]]:
    """(r, r + gap) for r = 0, stride, ... while r + gap < n_frames, at most `max_pairs` (evenly thinned)."""
    if gap < 1 or stride < 1:
        raise ConfigError(f"pair sampling: gap ({gap}) and stride ({stride}) must be >= 1")
    pairs = [(r, r + gap) for r in range(0, n_frames - gap, stride)]
    if max_pairs is not None and len(pairs) > max_pairs > 0:
        step = len(pairs) / max_pairs
        pairs = [pairs[int(i * step)] for i in range(max_pairs)]
    return pairs


def schedule(lengths: list[int], gap: int = 10, stride: int = 1, max_pairs: Optional[int] = None) -> list[FramePair]:
    """The whole online pass over several sequences, one after the other, each in frame order."""
    return [FramePair(s, r, t) for s, n in enumerate(lengths) for r, t in sample_pairs(n, gap, stride, max_pairs)]
