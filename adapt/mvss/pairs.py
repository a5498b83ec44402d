"""Frame pairs of an MVSS adaptation and the order in which the optimiser steps visit them.

A pair is a reference frame r and a target frame t = r + gap of one sequence (paper section IV-A).
Two schedules:
- "paper": one online pass, r = 0, stride, ... in video order, one sequence after the other, one
  pair per step (each pair seen once).
- "shuffled": the pairs of all sequences form one list; each epoch is a fresh permutation of it drawn
  from (seed, epoch), and step k takes the next `pairs_per_step` pairs of the concatenated epochs
  (the published MVSS code's sampler). The pairs of step k depend only on (seed, k), so a resumed run
  repeats the uninterrupted one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from mvss_geo.errors import ConfigError


@dataclass(frozen=True)
class FramePair:
    """One pair: sequence number (in the list given to the trainer) and two frame indices."""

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


def all_pairs(lengths: list[int], gap: int = 10, stride: int = 1, max_pairs: Optional[int] = None) -> list[FramePair]:
    """The pairs of every sequence, sequence by sequence, each in frame order."""
    return [FramePair(s, r, t) for s, n in enumerate(lengths) for r, t in sample_pairs(n, gap, stride, max_pairs)]


class PairSchedule:
    """Which pairs optimiser step k trains on (see the module docstring)."""

    def __init__(self, pairs: list[FramePair], schedule: str = "shuffled", pairs_per_step: int = 4,
                 epochs: float = 1.0, steps: Optional[int] = None, seed: int = 0) -> None:
        if schedule not in ("shuffled", "paper"):
            raise ConfigError(f"pair schedule must be shuffled|paper, got {schedule!r}")
        if pairs_per_step < 1:
            raise ConfigError(f"pairs_per_step must be >= 1, got {pairs_per_step}")
        self.pairs = list(pairs)
        self.schedule = schedule
        self.pairs_per_step = pairs_per_step
        self.seed = seed
        n = len(self.pairs)
        if schedule == "paper":
            self.n_steps = math.ceil(n / pairs_per_step) if n else 0
        else:
            self.n_steps = int(steps) if steps is not None else (math.ceil(epochs * n / pairs_per_step) if n else 0)
        self._perms: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self.n_steps

    def _epoch_order(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            rng = np.random.default_rng([self.seed, epoch, 0x5EED])
            self._perms = {epoch: rng.permutation(len(self.pairs))}
        return self._perms[epoch]

    def step(self, k: int) -> list[FramePair]:
        """The pairs of step k (0-based)."""
        if not 0 <= k < self.n_steps:
            raise IndexError(f"step {k} outside the schedule's {self.n_steps} steps")
        P, n = self.pairs_per_step, len(self.pairs)
        if self.schedule == "paper":
            return self.pairs[k * P:(k + 1) * P]
        out = []
        for j in range(k * P, (k + 1) * P):
            epoch, pos = divmod(j, n)
            out.append(self.pairs[int(self._epoch_order(epoch)[pos])])
        return out
