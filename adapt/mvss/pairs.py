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


#: how the pairs of several sequences are ordered in the one pass (each sequence stays in frame order)
ORDERS = ("sequential", "interleaved")


def schedule(lengths: list[int], gap: int = 10, stride: int = 1, max_pairs: Optional[int] = None,
             order: str = "sequential") -> list[FramePair]:
    """The whole online pass over several sequences, each in frame order.

    order "sequential": one sequence after the other (the paper). "interleaved": round-robin, one
    pair of each sequence in turn, so the network does not drift towards the last scene it saw.
    """
    if order not in ORDERS:
        raise ConfigError(f"pair schedule: order must be one of {list(ORDERS)}, got {order!r}")
    per_seq = [[FramePair(s, r, t) for r, t in sample_pairs(n, gap, stride, max_pairs)] for s, n in enumerate(lengths)]
    if order == "sequential":
        return [p for pairs in per_seq for p in pairs]
    longest = max((len(p) for p in per_seq), default=0)
    return [pairs[i] for i in range(longest) for pairs in per_seq if i < len(pairs)]
