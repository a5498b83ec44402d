"""TUM trajectory I/O, association, Umeyama alignment, ATE and RPE (evo as the oracle)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvss_geo.errors import TrajectoryError
from mvss_geo.geometry import se3
from mvss_geo.metrics import associate, ate, rpe, umeyama
from mvss_geo.trajectory_io import read_tum, write_tum

GT = "tum-trajectories/freiburg1_xyz-groundtruth.txt"
EST = "tum-trajectories/freiburg1_xyz-rgbdslam.txt"


def evo_ape(gt_file, est_file, correct_scale):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(gt_file))
    est = file_interface.read_tum_trajectory_file(str(est_file))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    est.align(ref, correct_scale=correct_scale)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((ref, est))
    return m.get_all_statistics(), len(ref.timestamps)


@pytest.mark.parametrize("align,scale", [("se3", False), ("sim3", True)])
def test_ate_agrees_with_evo(shared_data, align, scale):
    pytest.importorskip("evo")
    stats, n = evo_ape(shared_data / GT, shared_data / EST, scale)
    mine = ate(shared_data / GT, shared_data / EST, align=align)
    assert mine.stats.n == n == 785
    for key in ("rmse", "mean", "median", "max", "min", "std"):
        assert abs(getattr(mine.stats, key) - stats[key]) < 1e-6, key
    assert mine.stats.rmse == pytest.approx(0.013470 if align == "se3" else 0.013389, abs=1e-6)


def test_rpe_agrees_with_evo(shared_data):
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(shared_data / GT))
    est = file_interface.read_tum_trajectory_file(str(shared_data / EST))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    for delta in (1, 10):
        for rel, attr in ((metrics.PoseRelation.translation_part, "trans"),
                          (metrics.PoseRelation.rotation_angle_deg, "rot_deg")):
            m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames)
            m.process_data((ref, est))
            mine = getattr(rpe(shared_data / GT, shared_data / EST, delta=delta), attr)
            assert mine.rmse == pytest.approx(m.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
            assert mine.n == len(m.error)


def test_rigidly_moved_estimate_is_aligned_away(shared_data):
    # the "_drift" estimate is the same estimate expressed in another (rigidly moved) frame:
    # aligned, it scores the same; unaligned, it is off by more than 10 cm
    other = shared_data / "tum-trajectories/freiburg1_xyz-rgbdslam_drift.txt"
    good = ate(shared_data / GT, shared_data / EST).stats.rmse
    assert ate(shared_data / GT, other).stats.rmse == pytest.approx(good, abs=1e-6)
    assert ate(shared_data / GT, other, align="none").stats.rmse > 0.1
    assert ate(shared_data / GT, shared_data / EST, align="none").stats.rmse < 0.03


def test_umeyama_recovers_known_sim3():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    R = Rotation.from_euler("xyz", [10, -40, 70], degrees=True).as_matrix()
    y = 2.5 * x @ R.T + [1, 2, 3]
    R_, t_, s_ = umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(R_, R, atol=1e-10)
    np.testing.assert_allclose(t_, [1, 2, 3], atol=1e-10)
    assert s_ == pytest.approx(2.5)
    _, _, s1 = umeyama(x, y, with_scale=False)
    assert s1 == 1.0
    with pytest.raises(TrajectoryError, match="at least 3"):
        umeyama(x[:2], y[:2])
    # Collinear motion: the rotation about the line is free, but the fit is still exact.
    line = np.outer(np.arange(10.0), [1, 0, 0])
    R_l, t_l, _ = umeyama(line, line + [0, 1, 0])
    np.testing.assert_allclose(line @ R_l.T + t_l, line + [0, 1, 0], atol=1e-9)
    # A stationary estimate (identity baseline): SE(3) matches centroids, Sim(3) is undefined.
    still = np.zeros((10, 3))
    R0, t0, s0 = umeyama(still, x[:10])
    np.testing.assert_allclose(R0, np.eye(3))
    np.testing.assert_allclose(t0, x[:10].mean(axis=0))
    with pytest.raises(TrajectoryError, match="degenerate"):
        umeyama(still, x[:10], with_scale=True)
    # ... also when it sits far from the origin and its positions differ by rounding only
    far = np.full((10, 3), 3.7) + np.random.default_rng(3).normal(scale=1e-15, size=(10, 3))
    R1, t1, _ = umeyama(far, x[:10])
    np.testing.assert_allclose(R1, np.eye(3))
    np.testing.assert_allclose(t1, x[:10].mean(axis=0) - far.mean(axis=0))


def test_ate_perfect_rigid_and_scaled():
    rng = np.random.default_rng(1)
    n = 40
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    T[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.1, size=(n, 3))).as_matrix()
    G = se3(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [1, -1, 0.5])
    moved = G @ T
    t = np.arange(n) * 0.1
    assert ate((t, T), (t, moved)).stats.rmse < 1e-9  # any rigid offset is aligned away
    assert ate((t, T), (t, moved), align="none").stats.rmse > 0.5
    scaled = moved.copy()
    scaled[:, :3, 3] *= 0.5
    assert ate((t, T), (t, scaled), align="sim3").stats.rmse < 1e-9
    r = ate((t, T), (t, scaled), align="sim3")
    assert r.scale == pytest.approx(2.0)
    assert ate((t, T), (t, scaled), align="se3").stats.rmse > 1e-3
    assert rpe((t, T), (t, moved), delta=3).trans.rmse < 1e-9  # RPE is invariant to rigid alignment
    # arrays without timestamps are paired by index, NaN rows skipped
    holes = moved.copy()
    holes[5] = np.nan
    assert ate(T, holes).stats.n == n - 1
    # a known constant offset without alignment
    off = T.copy()
    off[:, :3, 3] += [0.03, 0.04, 0]
    res = ate((t, T), (t, off), align="none")
    assert res.stats.rmse == pytest.approx(0.05) and res.stats.max == pytest.approx(0.05)
    assert res.stats.std == pytest.approx(0.0, abs=1e-12)


def test_association_like_evo():
    ref = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    est = np.array([1.004, 2.02, 2.995])
    i, j = associate(ref, est, max_diff=0.01)
    assert i.tolist() == [1, 3] and j.tolist() == [0, 2]  # 2.02 is 0.02 away: dropped
    i, j = associate(ref, est, max_diff=0.03)
    assert i.tolist() == [1, 2, 3] and j.tolist() == [0, 1, 2]
    i, j = associate(ref, est + 10.0, max_diff=0.01, offset_est=-10.0)
    assert i.tolist() == [1, 3]
    # the shorter trajectory drives, so the result does not depend on the argument order
    i2, j2 = associate(est, ref, max_diff=0.01)
    assert i2.tolist() == [0, 2] and j2.tolist() == [1, 3]
    with pytest.raises(TrajectoryError, match="no matching timestamps"):
        ate((ref, np.tile(np.eye(4), (5, 1, 1))), (est + 100, np.tile(np.eye(4), (3, 1, 1))))


def test_tum_io_roundtrip_and_evo_reads_it(tmp_path):
    rng = np.random.default_rng(2)
    T = np.tile(np.eye(4), (6, 1, 1))
    T[:, :3, :3] = Rotation.random(6, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(size=(6, 3))
    t = 1305031102.0 + np.arange(6) / 30
    T[2] = np.nan  # a frame without a pose is left out
    p = write_tum(tmp_path / "sub" / "traj.txt", t, T, header="estimated by test")
    assert not list((tmp_path / "sub").glob(".*tmp"))
    t2, T2 = read_tum(p)
    np.testing.assert_allclose(t2, np.delete(t, 2), atol=1e-6)
    np.testing.assert_allclose(T2, np.delete(T, 2, axis=0), atol=1e-8)
    assert p.read_text().startswith("# estimated by test\n")
    pytest.importorskip("evo")
    from evo.tools import file_interface

    traj = file_interface.read_tum_trajectory_file(str(p))
    np.testing.assert_allclose(traj.positions_xyz, T2[:, :3, 3], atol=1e-8)


def test_trajectory_file_errors(tmp_path):
    with pytest.raises(TrajectoryError, match="trajectory file not found"):
        read_tum(tmp_path / "none.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"bad.txt:3: expected 8 columns .* got 7"):
        read_tum(bad)
    bad.write_text("1.0 0 0 x 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"bad.txt:1: not a number"):
        read_tum(bad)
    bad.write_text("1.0 0 0 0 0 0 0 0\n")
    with pytest.raises(TrajectoryError, match="zero quaternion"):
        read_tum(bad)
    bad.write_text("# only comments\n")
    assert read_tum(bad)[0].shape == (0,)
    with pytest.raises(TrajectoryError, match="same length"):
        ate(np.tile(np.eye(4), (4, 1, 1)), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(TrajectoryError, match="alignment must be one of"):
        ate(np.tile(np.eye(4), (4, 1, 1)), np.tile(np.eye(4), (4, 1, 1)), align="sim2")
    with pytest.raises(TrajectoryError, match="delta"):
        rpe(np.tile(np.eye(4), (4, 1, 1)), np.tile(np.eye(4), (4, 1, 1)), delta=0)


def _turning_path(n: int = 50, turn: float = 1.0, move: float = 1.0, yaw_only: float = 1.0) -> np.ndarray:
    """Poses along a curve; `turn` scales pitch and yaw (not roll), `move` the steps' translations."""
    T, out = np.eye(4), [np.eye(4)]
    for i in range(1, n):
        step = se3(Rotation.from_rotvec([0.004 * turn, 0.01 * turn * yaw_only, 0.003]).as_matrix(),
                   move * np.array([0.01, 0.002, 0.004 + 0.001 * np.sin(i)]))
        T = T @ step
        out.append(T)
    return np.stack(out)


def test_motion_ratios_measure_turning_and_moving_separately():
    from mvss_geo.metrics import motion_ratios

    ref = _turning_path()
    same = motion_ratios(ref, ref, delta=10)
    assert same.rotation == pytest.approx(1.0) and same.translation == pytest.approx(1.0)
    assert np.allclose(same.rotation_axes, 1.0)
    # turning 10 % less in pitch and yaw (a colour focal length 0.9x the assumed one), moving as far
    short = motion_ratios(ref, _turning_path(turn=0.9), delta=10)
    assert 0.88 < short.rotation < 0.93 and short.translation == pytest.approx(1.0, abs=0.02)
    assert short.rotation_axes[0] == pytest.approx(0.9, abs=0.03) and short.rotation_axes[1] == pytest.approx(0.9, abs=0.03)
    assert short.rotation_axes[2] == pytest.approx(1.0, abs=0.05)  # roll is not scaled
    far = motion_ratios(ref, _turning_path(move=1.1), delta=10)
    assert far.rotation == pytest.approx(1.0) and far.translation == pytest.approx(1.1, abs=0.01)
    # a rigid change of the world frame changes nothing
    G = se3(Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix(), np.array([1.0, 2.0, 3.0]))
    moved = motion_ratios(ref, G @ _turning_path(turn=0.9), delta=10)
    assert moved.rotation == pytest.approx(short.rotation)
    with pytest.raises(TrajectoryError, match="delta"):
        motion_ratios(ref, ref, delta=len(ref))
