"""Sequence arguments of the pose commands: dataset folders, or synthetic target scenes rendered on the fly.

`synth:SEED` or `synth:SEED:FRAMES` renders target-domain scene SEED of
mvss_geo.synth (developer B's generator) at 320x240 (FRAMES default 64);
anything else is opened with mvss_geo.datasets.open_sequence; `PATH@START:END`
takes frames START..END-1 of it (positions, END optional), e.g. to train on one
part of a video and evaluate on another (`odometry compare PATH --start A --end B`).
"""
from __future__ import annotations

from typing import Optional, Sequence

from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDSequence


def open_pose_sequence(spec: str, max_frames: Optional[int] = None, size: tuple[int, int] = (320, 240)) -> RGBDSequence:
    """One sequence from a folder path or a `synth:SEED[:FRAMES]` spec, cut to `max_frames` frames."""
    if spec.startswith("synth:"):
        from mvss_geo.synth import SynthConfig, render_sequence

        parts = spec.split(":")
        try:
            seed = int(parts[1])
            frames = int(parts[2]) if len(parts) > 2 else 64
        except (IndexError, ValueError) as exc:
            raise ConfigError(f"{spec!r}: synthetic sequences are written synth:SEED or synth:SEED:FRAMES") from exc
        if max_frames is not None:
            frames = min(frames, max_frames)
        return render_sequence(SynthConfig.for_domain("target"), seed, frames, size)
    from mvss_geo.datasets import SubsetSequence, open_sequence

    rng = None
    if "@" in spec:
        spec, _, part = spec.rpartition("@")
        try:
            a, _, b = part.partition(":")
            rng = (int(a or 0), int(b) if b else None)
        except ValueError as exc:
            raise ConfigError(f"{spec}@{part}: a frame range is written PATH@START:END") from exc
    seq = open_sequence(spec)
    if rng is not None:
        end = len(seq) if rng[1] is None else min(rng[1], len(seq))
        if not 0 <= rng[0] < end:
            raise ConfigError(f"{spec}@{part}: empty frame range for a sequence of {len(seq)} frames")
        seq = SubsetSequence(seq, range(rng[0], end))
    if max_frames is not None and max_frames < len(seq):
        seq = SubsetSequence(seq, range(max_frames))
    return seq


def open_pose_sequences(specs: Sequence[str], max_frames: Optional[int] = None) -> list[RGBDSequence]:
    return [open_pose_sequence(s, max_frames) for s in specs]
