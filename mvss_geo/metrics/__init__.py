"""Evaluation metrics: trajectory error (ATE, RPE) and instance segmentation P/R/F.

    from mvss_geo.metrics import ate, rpe, segmentation_prf
    ate("gt.txt", "est.txt", align="se3").stats.rmse          # metres, as evo_ape tum -a
    segmentation_prf(gt_labels, pred_labels).overlap_f          # fraction, as UCN multilabel_metrics
"""
from mvss_geo.metrics.segmentation import SegmentationScores, mean_scores, segmentation_prf
from mvss_geo.metrics.trajectory import (ATEResult, MotionRatios, RPEResult, Stats, align_trajectory, associate, ate,
                                         ate_rmse,                                          motion_ratios, rpe, umeyama)

__all__ = ["ate", "ate_rmse", "rpe", "motion_ratios", "MotionRatios", "associate", "umeyama", "align_trajectory", "ATEResult", "RPEResult", "Stats",
           "segmentation_prf", "mean_scores", "SegmentationScores"]
