"""The pose-error sweep's trajectories: ground truth plus drift and noise of a chosen ATE."""
import numpy as np
import pytest

from mvss_geo.errors import ConfigError
from mvss_geo.metrics import ate
from mvss_geo.trajectory_noise import perturb_trajectory


def _orbit(n: int = 64) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    th = np.linspace(0, 1.5, n)
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = 0.6 * np.cos(th), 0.6 * np.sin(th), 0.4
    return T


@pytest.mark.parametrize("target", [0.005, 0.02, 0.1])
def test_ate_of_the_perturbed_trajectory_is_the_target(target):
    T = _orbit()
    P = perturb_trajectory(T, target, seed=3)
    idx = np.arange(len(T), dtype=float)
    assert ate((idx, T), (idx, P)).stats.rmse == pytest.approx(target, rel=0.01)
    # rotations stay rotations, and the error grows along the trajectory (drift, not only jitter)
    R = P[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    err = np.linalg.norm(P[:, :3, 3] - T[:, :3, 3], axis=1)
    assert err[-16:].mean() > err[:16].mean()


def test_same_seed_same_trajectory_zero_is_the_truth_and_bad_input():
    T = _orbit()
    assert np.array_equal(perturb_trajectory(T, 0.01, seed=1), perturb_trajectory(T, 0.01, seed=1))
    assert not np.array_equal(perturb_trajectory(T, 0.01, seed=1), perturb_trajectory(T, 0.01, seed=2))
    assert np.array_equal(perturb_trajectory(T, 0.0), T)
    with pytest.raises(ConfigError):
        perturb_trajectory(T[:2], 0.01)
    with pytest.raises(ConfigError):
        perturb_trajectory(T, -1.0)


def test_compare_plans_the_sweep_rows_and_places_them_by_ate():
    pytest.importorskip("torch")
    from adapt.mvss.compare import CompareConfig, row_plan
    from adapt.mvss.report import f_vs_ate_rows

    cfg = CompareConfig(poses=("gt", "posegraph", "sfm"), ate_sweep=(1.0, 5.0),
                        pose_options={"sfm": {"self_train_steps": 5}})
    plan = dict(row_plan(cfg))
    assert plan["mvss-gt-ate1cm"]["pose_options"] == {"ate_m": 0.01, "seed": 0}
    assert plan["mvss-gt-ate5cm"]["pose"] == "gt" and plan["mvss-sfm"]["pose_options"] == {"self_train_steps": 5}
    f = {"overlap_f": 50.0, "boundary_f": 20.0}
    rows = [{"name": n, "ate_m": a, "adapted_scenes": f, "heldout_scenes": f}
            for n, a in (("mvss-gt-ate5cm", 0.05), ("mvss-gt", 0.0), ("mvss-posegraph", 0.001),
                         ("mvss-gt-ate1cm", 0.01), ("mvss-posegraph-gap4", 0.001))]
    sweep, real = f_vs_ate_rows(rows)
    assert [r["name"] for r in sweep] == ["mvss-gt", "mvss-gt-ate1cm", "mvss-gt-ate5cm"]
    assert [r["name"] for r in real] == ["mvss-posegraph"]
