"""Headline scores of an adaptation run: Overlap/Boundary F in percent, mean ATE of the tracked sequences."""
from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np

from mvss_geo.frame import RGBDSequence
from mvss_geo.metrics import ate_rmse
from mvss_geo.seg_eval import EvalResult, evaluate_segmenter

#: how the adaptation reports sample frames: up to `max_frames` spread over each sequence, 4 per network call
EVAL_OPTIONS = {"sampling": "spread", "batch": 4}


def evaluate_run(segmenter, sequences: Sequence[RGBDSequence], every: int = 1,
                 max_frames: Optional[int] = None) -> EvalResult:
    """`mvss_geo.seg_eval.evaluate_segmenter` with the sampling of the adaptation reports (EVAL_OPTIONS)."""
    return evaluate_segmenter(segmenter, sequences, every, max_frames, **EVAL_OPTIONS)


def mean_ate(trajectories: dict, sequences: Sequence[RGBDSequence]) -> Optional[float]:
    """Mean ATE RMSE (SE(3)-aligned) over the sequences a run tracked (None where no gt or no trajectory)."""
    vals = [ate_rmse(sequences[i].gt_poses, t.T_world_cam) for i, t in trajectories.items()]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def summarize(result: EvalResult, keys: Iterable[str] = ("overlap_p", "overlap_r", "overlap_f",
                                                          "boundary_p", "boundary_r", "boundary_f")) -> dict:
    """The headline numbers of an `EvalResult` in percent."""
    overall = result.scores.as_dict()
    return {k: 100.0 * overall[k] for k in keys}
