"""mvss-geo core: RGB-D data types, dataset readers, camera geometry, association and metrics.

    from mvss_geo import open_sequence, ate, segmentation_prf
    seq = open_sequence("path/to/sequence")          # GraspNet, 7-Scenes, TUM or a plain folder
    ate(seq.gt_poses, T_world_cam).stats.rmse         # metres, SE(3)-aligned

This package never imports torch: the learned parts live in `adapt`. Names other than the
errors and frame types are imported on first use, so `import mvss_geo` stays cheap.
"""
from __future__ import annotations

import importlib

from mvss_geo.errors import ConfigError, DataError, MvssError
from mvss_geo.frame import RGBDFrame, RGBDSequence

_LAZY = {
    "open_sequence": "mvss_geo.datasets", "SubsetSequence": "mvss_geo.datasets",
    "ate": "mvss_geo.metrics", "rpe": "mvss_geo.metrics", "ate_rmse": "mvss_geo.metrics",
    "segmentation_prf": "mvss_geo.metrics", "mean_scores": "mvss_geo.metrics",
    "evaluate_segmenter": "mvss_geo.seg_eval",
    "read_tum": "mvss_geo.trajectory_io", "write_tum": "mvss_geo.trajectory_io",
    "resize_rgbd": "mvss_geo.resize",
}
__all__ = ["MvssError", "DataError", "ConfigError", "RGBDFrame", "RGBDSequence", *sorted(_LAZY)]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mvss_geo' has no attribute {name!r}")
