"""benchmarks/bench_sfm_heldout.py: renders the held-out scenes, runs the backends, tabulates the ATE; and
benchmarks/bench_sfm_pair_gap.py, which scores the pairs the adaptation asks for."""
import json
from pathlib import Path

import numpy as np

from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    return load_benchmark("bench_sfm_heldout")


def test_summary_counts_scenes_at_twice_the_reference():
    rows = [{"seed": 0, "scene": "scene_0100", "ate_cm": {"a": 1.0, "constvel": 3.0}},
            {"seed": 1, "scene": "scene_0100", "ate_cm": {"a": 2.0, "constvel": 1.0}}]
    table = _bench().summarise(rows, ["a", "constvel"])
    assert "| 0 / scene_0100 | 1.00 | 3.00 |" in table
    assert "| mean | 1.50 | 2.00 |" in table
    assert "1.3x mean, 1/2 scenes >= 2x" in table  # constvel mean 2.0 / 1.5; only the first scene at >= 2x


def test_small_run_writes_scenes_table_and_json(tmp_path):
    bench = _bench()
    assert bench.main(["--seeds", "0", "--scenes", "1", "--frames", "6", "--size", "64x48",
                       "--backends", "constvel,identity", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "SYN_0" / "scenes" / "scene_0100" / "kinect").is_dir()
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert len(rows) == 1 and set(rows[0]["ate_cm"]) == {"constvel", "identity"}
    assert rows[0]["ate_cm"]["identity"] > rows[0]["ate_cm"]["constvel"]  # a moving camera: identity is worse
    assert "| median |" in (tmp_path / "table.md").read_text()


def test_pair_gap_bench_scores_pairs_of_the_self_trained_source(tmp_path):
    bench = load_benchmark("bench_sfm_pair_gap")
    assert bench.main(["--seeds", "0", "--scenes", "1", "--frames", "8", "--size", "64x48", "--steps", "1",
                       "--gap", "3", "--weights", str(ROOT / "adapt/weights/pose_synth_target.pt"),
                       "--options", "size=64x48,self_train_max_gap=2;size=64x48", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert [r["options"] for r in rows] == ["size=64x48,self_train_max_gap=2", "size=64x48"]
    assert all(0 < r["pair_t_cm"] < 100 and np.isfinite(r["ate_cm"]) for r in rows)
