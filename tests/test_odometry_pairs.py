"""Each backend recovers a known small motion between two real 7-Scenes frames (downsampled)."""
from __future__ import annotations

import numpy as np
import pytest

from mvss_geo.geometry import pose_difference
from odometry.registry import create
from odometry_helpers import gt_relative, small_frame

A, B = 40, 30  # 4.7 cm apart in the ground truth


@pytest.fixture(scope="module")
def kitchen(shared_data):
    from mvss_geo.datasets import open_sequence

    return open_sequence(shared_data / "7scenes-redkitchen")


@pytest.fixture(scope="module")
def pair(kitchen):
    return small_frame(kitchen, A, 2), small_frame(kitchen, B, 2), gt_relative(kitchen, A, B)


CASES = {
    "rgbd": {},
    "rgbd-open3d": {"engine": "open3d"},
    "rgbd-strided": {"source_stride": 2},
    "rgbd-intensity": {"method": "Intensity"},
    "icp": {"downsample": 1},
    "icp-colored": {"downsample": 1, "method": "colored"},
    "kiss": {"voxel_size": 0.03},
    "model": {},
    "posegraph": {"frontend_options": {"downsample": 1}},
}


@pytest.mark.parametrize("case", list(CASES))
def test_backend_recovers_known_motion(pair, case):
    fa, fb, T_true = pair
    name = case.split("-")[0]
    rel = create(name, **CASES[case]).estimate(fa, fb)
    assert rel.valid, rel.reason
    dt, dr = pose_difference(T_true, rel.T_b_a)
    motion = np.linalg.norm(T_true[:3, 3])
    assert motion > 0.04  # the identity would be 4.7 cm off
    # The GT (KinectFusion) is itself good to several mm on short pairs.
    assert dt < 0.016, f"{case}: {dt * 1000:.1f} mm off (motion {motion * 1000:.1f} mm)"
    assert np.degrees(dr) < 0.6, f"{case}: {np.degrees(dr):.2f} deg off"


def test_estimate_checked_consistent_real_pair(pair):
    fa, fb, _ = pair
    rel = create("rgbd").estimate_checked(fa, fb)
    assert rel.valid, rel.reason
    assert np.isfinite(rel.fitness) and rel.information.shape == (6, 6)


def test_estimate_checked_flags_wrong_pair(kitchen, pair):
    """A pair that cannot register (frame 0 against a frame far away) is not accepted."""
    fa, _, _ = pair
    far = small_frame(kitchen, 280, 2)
    rel = create("rgbd").estimate_checked(far, fa)
    assert not rel.valid and rel.reason


def test_backends_are_deterministic_and_restore_open3d_threads(shared_data):
    """Open3D's parallel reductions sum in a thread-dependent order (a tote pair ended 4.6 mm apart from
    run to run); with open3d_threads = 1 a repeated run is bit-identical, and the process-wide Open3D
    thread limit is back to what it was afterwards."""
    import open3d as o3d

    from mvss_geo.datasets import SubsetSequence, open_sequence

    seq = SubsetSequence(open_sequence(shared_data / "tote-sample"), range(0, 6))
    before = o3d.utility.get_max_threads()
    def run():
        src = create("rgbd", downsample=2)
        src.open3d_threads = 1
        return src.track(seq).T_world_cam

    runs = [run() for _ in range(3)]
    assert all(np.array_equal(runs[0], r) for r in runs[1:])
    assert o3d.utility.get_max_threads() == before
    assert np.all(np.isfinite(create("rgbd", downsample=2).track(seq).T_world_cam))  # default: all cores
