"""`kiss` configured for RGB-D depth: on a real close-range segment (the tote sample, sparse depth) it
tracks every frame and is at least as accurate as plain Open3D frame-to-frame odometry."""
from __future__ import annotations

import numpy as np

from mvss_geo.metrics import ate
from odometry.registry import create

#: the benchmark's baseline (benchmarks/bench_odometry.py): Open3D's own loop, default criteria
BASELINE = {"engine": "open3d", "criteria_iterations": [10, 5, 3], "constant_velocity": False, "information": False}


def test_kiss_tracks_the_tote_at_least_as_well_as_the_baseline(shared_data):
    from mvss_geo.datasets import SubsetSequence, open_sequence

    seq = SubsetSequence(open_sequence(shared_data / "tote-sample"), list(range(30)))
    kiss = create("kiss").track(seq)
    assert not kiss.unreliable, kiss.unreliable[:3]  # the projective fitness gate fits sparse depth
    base = create("rgbd", **BASELINE).track(seq)
    gt = np.asarray(seq.gt_poses)
    e_kiss, e_base = ate(gt, kiss.T_world_cam).rmse, ate(gt, base.T_world_cam).rmse
    assert e_kiss <= e_base, (e_kiss, e_base)
    assert e_kiss < 0.03
