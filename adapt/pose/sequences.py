"""Sequence arguments of the pose commands: dataset folders, or synthetic target scenes rendered on the fly.

`synth:SEED` or `synth:SEED:FRAMES` renders target-domain scene SEED of
mvss_geo.synth at 320x240 (FRAMES default 64); anything else is opened with
mvss_geo.datasets.open_sequence; `PATH@START:STOP[:STEP]` takes those frames of it
(the --frames syntax, attached to one path because --train takes several), e.g. to
train on one part of a video and evaluate on another (`odometry compare PATH --frames A:B`).
"""
from __future__ import annotations

from typing import Optional, Sequence

from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDSequence


def open_pose_sequence(spec: str, max_frames: Optional[int] = None, size: tuple[int, int] = (320, 240),
                       **reader_options) -> RGBDSequence:
    """One sequence from a folder path (opened with `reader_options`, e.g. K) or a `synth:SEED[:FRAMES]`
    spec, cut to `max_frames` frames."""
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
    from mvss_geo.command_line import parse_frame_range
    from mvss_geo.datasets import SubsetSequence, open_sequence

    frames = None
    if "@" in spec:
        spec, _, frames = spec.rpartition("@")
    seq = open_sequence(spec, **reader_options)
    if frames is not None:
        idx = range(len(seq))[parse_frame_range(frames, f"{spec}@")]
        if not len(idx):
            raise ConfigError(f"{spec}@{frames}: empty frame range for a sequence of {len(seq)} frames")
        seq = SubsetSequence(seq, idx)
    if max_frames is not None and max_frames < len(seq):
        seq = SubsetSequence(seq, range(max_frames))
    return seq


def open_pose_sequences(specs: Sequence[str], max_frames: Optional[int] = None, **reader_options) -> list[RGBDSequence]:
    return [open_pose_sequence(s, max_frames, **reader_options) for s in specs]
