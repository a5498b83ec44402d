"""benchmarks/study_error_modes.py: the oracle repairs and counts of split and false clusters."""
import numpy as np

from mvss_geo.metrics import segmentation_prf

from conftest import load_benchmark


def test_repairs_merge_splits_and_drop_false_clusters():
    study = load_benchmark("study_error_modes")
    gt = np.zeros((8, 12), dtype=np.int32)
    gt[1:6, 1:5] = 1
    gt[1:6, 7:11] = 2
    gt[0, 0] = -1                       # ignored pixel
    pred = np.zeros_like(gt)
    pred[1:6, 1:3] = 1                  # object 1 split in two clusters
    pred[1:6, 3:5] = 2
    pred[1:6, 7:11] = 3                 # object 2 whole
    pred[7, :6] = 4                     # a false cluster on the background
    fixed = study.repairs(gt, pred)
    assert set(fixed) == {"as is", "merge", "drop", "both"}
    assert np.array_equal(fixed["as is"], pred)
    assert len(np.unique(fixed["merge"][1:6, 1:5])) == 1 and fixed["merge"][7, 0] == 4
    assert (fixed["drop"][7] == 0).all() and np.array_equal(fixed["drop"][:7], pred[:7])
    assert segmentation_prf(gt, fixed["both"]).overlap_f == 1.0
    f = {k: segmentation_prf(gt, v).overlap_f for k, v in fixed.items()}
    assert f["as is"] < f["merge"] < f["both"] and f["as is"] < f["drop"] < f["both"]
    assert study.error_counts(gt, pred) == (2, 1, 1)
