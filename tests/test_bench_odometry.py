"""benchmarks/bench_odometry.py: sequence presets, windows, and the worst-ratio summary."""
from pathlib import Path

import numpy as np
import pytest

from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    return load_benchmark("bench_odometry")


def test_presets_expand_without_duplicates():
    b = _bench()
    names = b.expand("real,kitchen-0-99,synth")
    assert names[:3] == ["kitchen-0-99", "kitchen-100-199", "kitchen-200-299"]
    assert names.count("kitchen-0-99") == 1 and "tote" in names and names[-1] == "synth"


def test_summary_headline_is_the_worst_ratio():
    rows = [{"sequence": s, "label": lab, "ate_rmse_m": a, "ate_ratio": a / base, "speed_ratio": sp}
            for s, base in (("s1", 0.02), ("s2", 0.01))
            for lab, a, sp in (("baseline", base, 1.0), ("x", base * (0.2 if s == "s1" else 1.5), 2.0))]
    by = {s["label"]: s for s in _bench().summary(rows)}
    assert by["x"]["worst_ratio"] == pytest.approx(1.5) and by["x"]["worst_on"] == "s2"
    assert by["x"]["mean_ratio"] == pytest.approx(0.85) and by["x"]["worse_than_base"] == ["s2"]
    assert by["baseline"]["worst_ratio"] == pytest.approx(1.0)


def test_kitchen_window_is_inclusive_and_checked(shared_data):
    b = _bench()
    seq = b.load_sequence("kitchen-10-14", ROOT / "runs" / "unused")
    assert len(seq) == 5 and np.isfinite(seq.gt_poses).all()
    with pytest.raises(SystemExit, match="outside"):
        b.load_sequence("kitchen-10-5000", ROOT / "runs" / "unused")


def test_agreement_of_trajectories_measures_each_pair():
    n = 30
    ref = np.tile(np.eye(4), (n, 1, 1))
    ref[:, 0, 3] = np.linspace(0, 0.3, n)
    noisy = ref.copy()
    noisy[:, 1, 3] += 0.01 * np.where(np.arange(n) % 2, 1.0, -1.0)   # 1 cm zig-zag across the path
    matrix = _bench().agreement({"reference": ref, "same": ref.copy(), "noisy": noisy})
    assert matrix["reference"]["same"][0] == pytest.approx(0.0, abs=1e-9)
    ate, rpe = matrix["reference"]["noisy"]
    assert ate == pytest.approx(0.01, rel=0.05) and rpe == pytest.approx(0.02, rel=0.05)
    assert matrix["noisy"]["reference"][0] == pytest.approx(ate, rel=0.05)
    assert "noisy" in _bench().agreement_table(matrix)


def test_own_errors_recover_independent_errors_from_pairwise_distances():
    e = {"a": 0.003, "b": 0.006, "c": 0.004, "d": 0.010}
    matrix = {x: {y: (float(np.hypot(e[x], e[y])), 0.0) for y in e if y != x} for x in e}
    own = _bench().own_errors(matrix)
    assert own == pytest.approx(e, abs=1e-6)
    assert _bench().own_errors({"a": {"b": (0.01, 0.0)}, "b": {"a": (0.01, 0.0)}}) == {}


def test_a_backend_label_may_carry_options():
    b = _bench()
    assert b.backend_spec("kiss(voxel_per_depth=0.02;downsample=1)") == (
        "kiss", {"voxel_per_depth": 0.02, "downsample": 1})
    assert b.backend_spec("baseline")[0] == "rgbd"
    with pytest.raises(SystemExit, match="unknown backend 'nope'"):
        b.backend_spec("nope(x=1)")
    from mvss_geo.errors import ConfigError
    with pytest.raises(ConfigError, match="takes no option"):
        b.backend_spec("kiss(voxel=1)")
