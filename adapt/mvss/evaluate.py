"""Segmentation and pose scores of an adaptation run: Overlap/Boundary P/R/F against labels, ATE against gt."""
from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np

from adapt.segmenter import Segmenter
from mvss_geo.errors import DataError
from mvss_geo.frame import RGBDSequence
from mvss_geo.metrics import mean_scores, segmentation_prf
from odometry.base import Trajectory


def eval_indices(n_frames: int, every: int = 1, max_frames: Optional[int] = None) -> list[int]:
    """Frames evaluated: every `every`-th, at most `max_frames` (evenly thinned)."""
    idx = list(range(0, n_frames, max(1, every)))
    if max_frames is not None and len(idx) > max_frames > 0:
        step = len(idx) / max_frames
        idx = [idx[int(i * step)] for i in range(max_frames)]
    return idx


def evaluate_segmenter(
    segmenter: Segmenter, sequences: Sequence[RGBDSequence], every: int = 1,
    max_frames: Optional[int] = None, batch: int = 4,
) -> dict:
    """Mean Overlap/Boundary P/R/F (fractions) of `segmenter` over the labelled frames of `sequences`.

    Labels are compared at the frames' full resolution (predictions are upsampled by nearest
    neighbour, as `Segmenter.segment` does). Returns {"overall": scores, "per_sequence": [...]}.
    """
    per_seq, all_scores = [], []
    for seq in sequences:
        scores = []
        idx = eval_indices(len(seq), every, max_frames)
        for s in range(0, len(idx), batch):
            frames = [seq[i] for i in idx[s:s + batch]]
            if any(f.labels is None for f in frames):
                raise DataError(f"{seq.name or seq.path}: frame without labels, cannot evaluate segmentation")
            preds = segmenter.segment_batch(frames)
            scores += [segmentation_prf(f.labels, p) for f, p in zip(frames, preds)]
        all_scores += scores
        per_seq.append({"sequence": seq.name, "frames": len(idx), **mean_scores(scores).as_dict()})
    return {"overall": mean_scores(all_scores).as_dict(), "per_sequence": per_seq}


def trajectory_ate(trajectory: Trajectory, gt_poses: Optional[np.ndarray]) -> Optional[float]:
    """ATE RMSE (m, SE(3)-aligned) of a tracked trajectory against ground truth; None without gt."""
    from mvss_geo.metrics import ate

    if gt_poses is None:
        return None
    return float(ate(np.asarray(gt_poses), np.asarray(trajectory.T_world_cam), align="se3").stats.rmse)


def mean_ate(trajectories: dict, sequences: Sequence[RGBDSequence]) -> Optional[float]:
    """Mean ATE RMSE over the sequences a run tracked (None where no gt or no trajectory)."""
    vals = [trajectory_ate(t, sequences[i].gt_poses) for i, t in trajectories.items()]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def summarize(scores: dict, keys: Iterable[str] = ("overlap_p", "overlap_r", "overlap_f",
                                                    "boundary_p", "boundary_r", "boundary_f")) -> dict:
    """The headline numbers of `evaluate_segmenter` in percent."""
    return {k: 100.0 * scores["overall"][k] for k in keys}
