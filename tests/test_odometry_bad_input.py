"""Bad input: no valid depth, a huge jump, a repeated frame, unsorted timestamps. The run finishes,
flags those frames with a reason, recovers, and the TUM file stays valid."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mvss_geo.frame import InMemorySequence
from mvss_geo.trajectory_io import read_tum
from odometry.pipeline import write_trajectory
from odometry.registry import create
from odometry_helpers import small_frame

NO_DEPTH, REPEAT, JUMP, UNSORTED = 3, 5, 7, 9


@pytest.fixture(scope="module")
def bad_sequence(shared_data):
    from mvss_geo.datasets import open_sequence

    kitchen = open_sequence(shared_data / "7scenes-redkitchen")
    frames = [small_frame(kitchen, i, 4) for i in range(0, 24, 2)]  # 12 frames, 160x120
    frames[NO_DEPTH] = dataclasses.replace(frames[NO_DEPTH], depth_m=np.zeros_like(frames[NO_DEPTH].depth_m))
    frames[REPEAT] = dataclasses.replace(frames[REPEAT - 1], timestamp=frames[REPEAT].timestamp, name="repeat")
    frames[JUMP] = dataclasses.replace(small_frame(kitchen, 250, 4), timestamp=frames[JUMP].timestamp, name="jump")
    frames[UNSORTED] = dataclasses.replace(frames[UNSORTED], timestamp=frames[UNSORTED - 1].timestamp - 0.01)
    return InMemorySequence(frames=frames, name="bad")


@pytest.mark.parametrize("name,options", [
    ("rgbd", {}),
    ("posegraph", {"frontend_options": {}, "keyframe_every": 3}),
    ("kiss", {"voxel_size": 0.03}),
    ("model", {}),
    ("icp", {"downsample": 1, "local_model": True}),
    ("fusion", {"sources": [["rgbd", {}, 1.0], ["kiss", {"voxel_size": 0.03}, 1.5]]}),
])
def test_bad_frames_flagged_and_recovered(bad_sequence, name, options, tmp_path):
    traj = create(name, **options).track(bad_sequence)
    n = len(bad_sequence)
    assert len(traj) == n and np.isfinite(traj.T_world_cam).all()
    flagged = dict(traj.unreliable)
    assert "no valid depth" in flagged.get(NO_DEPTH, "")
    assert "repeated frame" in flagged.get(REPEAT, "")
    assert JUMP in flagged, flagged
    assert "timestamp" in flagged.get(UNSORTED, "")
    # recovery: the frames after the bad ones are tracked again
    assert traj.valid[JUMP + 1] and traj.valid[UNSORTED + 1] and traj.valid[-1], flagged
    # a frame without a measurement keeps a prediction, not an identity pose
    assert not np.allclose(traj.T_world_cam[NO_DEPTH], np.eye(4))
    # the repeated frame keeps the constant-velocity prediction: close to its neighbours
    step = np.linalg.norm(traj.T_world_cam[REPEAT][:3, 3] - traj.T_world_cam[REPEAT - 1][:3, 3])
    assert step < 0.02
    # the frames after the jump continue the good trajectory (compared with the ground truth)
    gt = bad_sequence.gt_poses
    from mvss_geo.metrics import ate

    ok = [i for i in range(n) if traj.valid[i] or i == UNSORTED]
    assert ate(gt[ok], traj.T_world_cam[ok], align="none").rmse < 0.03  # the jump frame is metres away

    path, dropped = write_trajectory(tmp_path / "t.txt", traj)
    ts, T = read_tum(path)
    assert np.all(np.diff(ts) > 0)  # sorted, one pose per time
    assert len(ts) == n - len(dropped)
    assert np.isfinite(T).all()


def test_first_frame_without_depth_is_an_error(bad_sequence):
    from mvss_geo.errors import TrackingError

    frames = [bad_sequence[NO_DEPTH]] + [bad_sequence[i] for i in range(2)]
    with pytest.raises(TrackingError, match="first frame"):
        create("rgbd").track(InMemorySequence(frames=frames))
