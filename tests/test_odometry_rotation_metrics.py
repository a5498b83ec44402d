"""Rotation errors on a real 7-Scenes reference, whose stored rotation matrices are slightly off
orthonormal (det ~0.99986): they must read as evo reads them (evo converts poses to unit quaternions)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mvss_geo.metrics import rpe


def _reference(shared_data, n: int = 60):
    from mvss_geo.datasets import open_sequence

    seq = open_sequence(shared_data / "7scenes-redkitchen")
    return np.asarray(seq.gt_poses[:n], dtype=np.float64)


def _evo_like_rot_rpe_deg(ref: np.ndarray, est: np.ndarray, delta: int = 1) -> float:
    """Rotation RPE RMSE computed the way evo does it, independently of mvss_geo: every pose to a unit
    quaternion (scipy's nearest rotation), relative rotations composed as quaternions, angle of the error."""
    q_ref = Rotation.from_matrix(ref[:, :3, :3])
    q_est = Rotation.from_matrix(est[:, :3, :3])
    i = np.arange(0, len(ref) - delta, delta)
    j = i + delta
    rel_ref = q_ref[i].inv() * q_ref[j]
    rel_est = q_est[i].inv() * q_est[j]
    err = (rel_ref.inv() * rel_est).magnitude()
    return float(np.degrees(np.sqrt(np.mean(err ** 2))))


def test_rotation_rpe_on_7scenes_matches_evo(shared_data):
    ref = _reference(shared_data)
    assert abs(np.linalg.det(ref[:, :3, :3]) - 1).max() > 1e-5  # the reference really is non-orthonormal
    rng = np.random.default_rng(0)
    # an estimate: the reference with a small random rotation drift (about 0.1 deg per frame)
    est = ref.copy()
    drift = Rotation.identity()
    for k in range(len(est)):
        drift = drift * Rotation.from_rotvec(rng.normal(0, 0.1, 3) * np.pi / 180)
        est[k, :3, :3] = drift.as_matrix() @ ref[k, :3, :3]
    for delta in (1, 5):
        mine = rpe(ref, est, delta=delta).rot_deg.rmse
        evo = _evo_like_rot_rpe_deg(ref, est, delta)
        assert evo > 0.05
        assert abs(mine - evo) <= 0.01 * evo, (delta, mine, evo)


def test_reference_against_its_orthonormalised_self_has_no_rotation_rpe(shared_data):
    ref = _reference(shared_data)
    U, _, Vt = np.linalg.svd(ref[:, :3, :3])
    clean = ref.copy()
    clean[:, :3, :3] = U @ Vt
    r = rpe(ref, clean, delta=1)
    assert r.rot_deg.rmse < 1e-3  # the trace formula on the raw matrices read ~1 deg here
    assert r.trans.rmse < 1e-5
