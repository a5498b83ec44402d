"""benchmarks/study_fusion_weights.py: the sources' noise estimated from their disagreement and jitter."""
import numpy as np
from scipy.spatial.transform import Rotation

from conftest import load_benchmark


def _trajectory(motions: np.ndarray) -> np.ndarray:
    """N x 4 x 4 camera-to-world poses composed from (N-1) x 6 frame-to-frame motions."""
    T = [np.eye(4)]
    for xi in motions:
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
        step[:3, 3] = xi[3:]
        T.append(T[-1] @ step)
    return np.stack(T)


def test_noise_ratio_of_two_sources_is_recovered_from_the_trajectories_alone():
    study = load_benchmark("study_fusion_weights")
    rng = np.random.default_rng(0)
    n = 600
    t = np.arange(n - 1)[:, None]
    true = np.concatenate([0.01 * np.sin(t / 400 + np.arange(3)), 0.01 * np.cos(t / 300 + np.arange(3))], axis=1)
    sigma_a, sigma_b = 1e-4, 3e-4            # per-motion noise: source b three times noisier
    poses = [_trajectory(true + sigma * rng.standard_normal(true.shape)) for sigma in (sigma_a, sigma_b)]
    valid = [np.ones(n, bool), np.ones(n, bool)]
    var = study.estimated_variances(poses, valid)
    ratio = np.sqrt(var[1] / var[0])
    assert np.allclose(ratio, 3.0, rtol=0.25), ratio
    # a variance is that of a motion's 3-vector: 3 sigma^2
    assert np.allclose(var[0], 3 * sigma_a**2, rtol=0.3) and np.allclose(var[1], 3 * sigma_b**2, rtol=0.3)
    valid[1][::7] = False                    # frames a source flagged are left out of every estimate
    assert np.isfinite(study.estimated_variances(poses, valid)).all()
