"""`fusion`: several pose sources' trajectories fused in one graph (odometry/fusion.py)."""
from __future__ import annotations

import numpy as np
import pytest

from mvss_geo.errors import ConfigError
from mvss_geo.frame import InMemorySequence
from mvss_geo.geometry import se3_inv
from mvss_geo.metrics import ate
from odometry.base import PoseSource, Trajectory
from odometry.fusion import FusedTracking
from odometry.registry import create, register
from scipy.spatial.transform import Rotation


def _arc(n: int = 60) -> np.ndarray:
    """A smooth camera path (0.6 m over 60 frames), turning ~0.5 deg and moving ~1 cm per frame."""
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = Rotation.from_rotvec([0.002 * i, 0.009 * i, 0.0]).as_matrix()
        T[i, :3, 3] = [0.01 * i, 0.002 * np.sin(i / 7), 0.003 * i]
    return T


def _noisy(T: np.ndarray, seed: int, sigma_t: float = 0.003, sigma_r: float = 0.002) -> np.ndarray:
    """The path re-chained from its steps, each step perturbed (independent noise per seed)."""
    rng = np.random.default_rng(seed)
    out = [T[0]]
    for i in range(1, len(T)):
        step = se3_inv(T[i - 1]) @ T[i]
        d = np.eye(4)
        d[:3, :3] = Rotation.from_rotvec(rng.normal(0, sigma_r, 3)).as_matrix()
        d[:3, 3] = rng.normal(0, sigma_t, 3)
        out.append(out[-1] @ step @ d)
    return np.stack(out)


def _fuser(**kw) -> FusedTracking:
    return FusedTracking(sources=[["given-trajectory-test", {}, 1.0]], **kw)


@register("given-trajectory-test")
class _Given(PoseSource):
    """A source that returns a given trajectory (set `trajectory` before `track`)."""

    trajectory: Trajectory = None

    def __init__(self, **_):
        pass

    def estimate(self, frame_a, frame_b, init_T_b_a=None):
        raise NotImplementedError

    def track(self, sequence, progress=False):
        return self.trajectory


def test_fused_steps_average_out_independent_errors():
    truth = _arc()
    a, b = _noisy(truth, 1), _noisy(truth, 2)
    ok = np.ones(len(truth), bool)
    fz = _fuser()
    fused, spanned = fz.fuse([a, b], [ok, ok], [1.0, 1.0])
    assert spanned.all()
    err = {k: ate(truth, T, align="se3").rmse for k, T in (("a", a), ("b", b), ("fused", fused))}
    assert err["fused"] < 0.85 * min(err["a"], err["b"]), err
    # the scale weighs a source: far above 1 it hardly counts, far below it dominates
    only_a, _ = fz.fuse([a, b], [ok, ok], [1.0, 1e3])
    only_b, _ = fz.fuse([a, b], [ok, ok], [1.0, 1e-3])
    assert np.abs(only_a[:, :3, 3] - a[:, :3, 3]).max() < 1e-3
    assert ate(b, only_b, align="se3").rmse < 1e-3


def test_flags_follow_the_sources():
    truth = _arc(30)
    a_ok = np.ones(30, bool)
    b_ok = np.ones(30, bool)
    a_ok[5] = b_ok[5] = False       # both lose frame 5 (a repeated frame): bridged, flagged
    a_ok[8] = False                 # only a loses frame 8: b measures it
    a_ok[12:18] = b_ok[12:18] = False  # both lost for 6 frames: nothing links 18 to 11
    sources = []
    for name, ok in (("a", a_ok), ("b", b_ok)):
        src = _Given()
        src.name = name
        src.trajectory = Trajectory(T_world_cam=_noisy(truth, ord(name)), timestamps=np.arange(30.0), valid=ok,
                                    reasons=["" if v else f"lost {name}" for v in ok], frame_names=[str(i) for i in range(30)],
                                    ms_per_frame=np.full(30, 2.0))
        sources.append((src, 1.0))
    fz = _fuser()
    fz.sources = sources
    seq = InMemorySequence(frames=[object()] * 30, name="given")  # frames are not read by the given sources
    traj = fz.track(seq)
    flagged = dict(traj.unreliable)
    assert set(flagged) == {5, 12, 13, 14, 15, 16, 17, 18}, flagged
    assert flagged[5] == "a: lost a; b: lost b"
    assert "no source links" in flagged[18]
    assert np.isfinite(traj.T_world_cam).all()
    assert np.allclose(traj.ms_per_frame[:-1], 4.0)  # the sources' costs add up


def test_bad_sources_are_refused():
    with pytest.raises(ConfigError, match="itself"):
        create("fusion", sources=[["fusion", {}, 1.0]])
    with pytest.raises(ConfigError, match="scale"):
        create("fusion", sources=[["rgbd", {}, 0.0]])
    with pytest.raises(ConfigError, match="backend, options, sigma scale"):
        create("fusion", sources=[["rgbd", {}]])
    with pytest.raises(ConfigError, match="unknown pose backend"):
        create("fusion", sources=[["nope", {}, 1.0]])
    with pytest.raises(ConfigError, match="max_bridge"):
        create("fusion", max_bridge=0)
