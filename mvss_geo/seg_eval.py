"""Evaluate any segmenter (an object with `segment(frame) -> HxW labels`) on labelled frames. No torch.

    from mvss_geo.seg_eval import split_sequences, evaluate_segmenter
    result = evaluate_segmenter(segmenter, split_sequences("runs/synth", "heldout"), every=4)
    print(result.scores.overlap_f)

Frames come from the GraspNet-layout datasets written by `mvss synth`
(ROOT/splits.json names the scene ids of each split) or from any sequence readable
by `mvss_geo.datasets.open_sequence` that carries labels.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional, Protocol, Union

import numpy as np

from mvss_geo.errors import DataError
from mvss_geo.frame import RGBDFrame, RGBDSequence
from mvss_geo.metrics import SegmentationScores, mean_scores, segmentation_prf

log = logging.getLogger(__name__)


class FrameSegmenter(Protocol):
    def segment(self, frame: RGBDFrame) -> np.ndarray: ...


def split_scene_ids(root: Union[str, Path], split: str) -> list[int]:
    """Scene ids of `split` ("adapt", "heldout", "train" or "all") of a synthetic GraspNet-layout root."""
    from mvss_geo.datasets.graspnet_writer import read_splits

    info = read_splits(root)
    splits = info.get("splits", {})
    if not splits:
        scenes = sorted(int(p.name.split("_")[1]) for p in (Path(root) / "scenes").glob("scene_*"))
        if not scenes:
            raise DataError(f"{root}: no splits.json and no scenes/scene_XXXX folders")
        if split != "all":
            raise DataError(f"{root}: no splits.json to look split {split!r} up in; use --split all")
        return scenes
    if split == "all":
        return sorted(i for ids in splits.values() for i in ids)
    if split not in splits:
        raise DataError(f"{root}/splits.json: no split {split!r}; it has {sorted(splits)}")
    return list(splits[split])


def split_sequences(root: Union[str, Path], split: str, **reader_options) -> list[RGBDSequence]:
    """The GraspNet sequences (with labels) of the scenes of `split` under `root`."""
    from mvss_geo.datasets import GraspNetSequence

    return [GraspNetSequence(root, scene=i, **reader_options) for i in split_scene_ids(root, split)]


#: how `max_frames` picks frames: the first ones, or evenly spread over the sequence
SAMPLINGS = ("first", "spread")


def frame_indices(n_frames: int, every: int = 1, max_frames: Optional[int] = None, sampling: str = "first") -> list[int]:
    """Positions evaluated in a sequence of `n_frames`: every `every`-th, at most `max_frames`
    (sampling "first": the first ones; "spread": evenly thinned over the whole sequence)."""
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    idx = list(range(0, n_frames, max(1, int(every))))
    if max_frames is None:
        return idx
    if sampling == "first":
        return idx[: int(max_frames)]
    if len(idx) > max_frames > 0:
        step = len(idx) / max_frames
        idx = [idx[int(i * step)] for i in range(max_frames)]
    return idx


def iter_frames(sequences: Iterable[RGBDSequence], every: int = 1, max_frames: Optional[int] = None,
                sampling: str = "first"):
    """The frames of `frame_indices` of each sequence, in order."""
    for seq in sequences:
        for i in frame_indices(len(seq), every, max_frames, sampling):
            yield seq[i]


@dataclass
class EvalResult:
    """Scores of `evaluate_segmenter`: the mean over all images, each image's, and each sequence's mean."""

    scores: SegmentationScores
    per_image: list[SegmentationScores] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    seconds_per_frame: float = 0.0
    per_sequence: list[dict] = field(default_factory=list)

    def table_row(self, name: str) -> str:
        """Markdown row: name | Overlap P R F | Boundary P R F (percent)."""
        s = self.scores
        vals = [s.overlap_p, s.overlap_r, s.overlap_f, s.boundary_p, s.boundary_r, s.boundary_f]
        return f"| {name} | " + " | ".join(f"{100 * v:.1f}" for v in vals) + f" | {s.n_images} |"

    def as_dict(self) -> dict:
        """{"overall": mean scores, "per_sequence": [{"sequence", "frames", scores...}]} (fractions)."""
        return {"overall": self.scores.as_dict(), "per_sequence": list(self.per_sequence)}


def evaluate_segmenter(segmenter: FrameSegmenter, sequences: Iterable[RGBDSequence], every: int = 1,
                       max_frames: Optional[int] = None, sampling: str = "first", batch: int = 1) -> EvalResult:
    """Overlap/Boundary P/R/F (REFERENCE.md section 2, mean over images) of `segmenter` on labelled frames.

    Frames: `frame_indices(len(seq), every, max_frames, sampling)` of each sequence. With `batch` > 1 and a
    segmenter that has `segment_batch(frames)`, frames are segmented that many at a time (faster for a network).
    Labels are compared at the frames' full resolution.
    """
    per, names, per_seq, t_seg = [], [], [], 0.0
    batched = batch > 1 and hasattr(segmenter, "segment_batch")
    for seq in sequences:
        idx = frame_indices(len(seq), every, max_frames, sampling)
        scores = []
        for s in range(0, len(idx), batch if batched else 1):
            frames = [seq[i] for i in idx[s:s + (batch if batched else 1)]]
            for f in frames:
                if f.labels is None:
                    raise DataError(f"{seq.name or seq.path}: frame {f.name}: no ground-truth labels to evaluate against")
            t0 = time.perf_counter()
            preds = segmenter.segment_batch(frames) if batched else [segmenter.segment(f) for f in frames]
            t_seg += time.perf_counter() - t0
            scores += [segmentation_prf(f.labels, p) for f, p in zip(frames, preds)]
            names += [f.name for f in frames]
        per += scores
        if scores:
            per_seq.append({"sequence": seq.name, "frames": len(idx), **mean_scores(scores).as_dict()})
    if not per:
        raise DataError("evaluate_segmenter: no frames")
    return EvalResult(mean_scores(per), per, names, t_seg / len(per), per_seq)


TABLE_HEADER = ("| method | Overlap P | Overlap R | Overlap F | Boundary P | Boundary R | Boundary F | images |\n"
                "|---|---|---|---|---|---|---|---|")


# ------------------------------------------------------------------ output
def label_palette(n: int) -> np.ndarray:
    """(n + 1) x 3 uint8 distinct colours; row 0 (background) is black."""
    rng = np.random.default_rng(12345)
    pal = rng.integers(40, 256, size=(max(n, 1) + 1, 3)).astype(np.uint8)
    pal[0] = 0
    return pal


def overlay_labels(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """HxWx3 uint8: objects tinted with one colour each, their boundaries white, background untouched."""
    lab = np.clip(labels, 0, None).astype(np.int64)
    pal = label_palette(int(lab.max()))
    out = rgb.astype(np.float32)
    fg = lab > 0
    out[fg] = (1 - alpha) * out[fg] + alpha * pal[lab[fg]]
    edge = np.zeros_like(fg)
    edge[:, :-1] |= lab[:, :-1] != lab[:, 1:]
    edge[:-1, :] |= lab[:-1, :] != lab[1:, :]
    out[edge & (fg | np.roll(fg, 1, 0) | np.roll(fg, 1, 1))] = 255
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "frame"


def write_segmentation(out_dir: Union[str, Path], frame: RGBDFrame, labels: np.ndarray) -> tuple[Path, Path]:
    """out_dir/labels/NAME.png (uint8, uint16 above 255 objects; 0 background) and out_dir/overlay/NAME.png."""
    from mvss_geo.io_utils import atomic_imwrite

    out_dir = Path(out_dir)
    name = safe_name(frame.name)
    lab = np.asarray(labels)
    lab_png = atomic_imwrite(out_dir / "labels" / f"{name}.png", lab.astype(np.uint8 if lab.max() < 256 else np.uint16))
    ov_png = atomic_imwrite(out_dir / "overlay" / f"{name}.png", overlay_labels(frame.rgb, lab))
    return lab_png, ov_png
