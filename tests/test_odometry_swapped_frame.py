"""A frame from elsewhere in the video (a 7-Scenes frame replaced by the frame 35 steps later, 13 cm
away): its registration may pass every check of its own, but it disagrees with the motion model, so it
is flagged, does not seed the next guess, and the rest of the trajectory stays as good as a clean run."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mvss_geo.frame import InMemorySequence
from mvss_geo.metrics import ate
from odometry.registry import create
from odometry_helpers import small_frame

N, SWAP, AHEAD = 30, 12, 35


@pytest.fixture(scope="module")
def sequences(shared_data):
    from mvss_geo.datasets import open_sequence

    kitchen = open_sequence(shared_data / "7scenes-redkitchen")
    clean = [small_frame(kitchen, i, 2) for i in range(N)]  # 320x240
    swapped = list(clean)
    swapped[SWAP] = dataclasses.replace(small_frame(kitchen, SWAP + AHEAD, 2), timestamp=clean[SWAP].timestamp,
                                        T_world_cam=clean[SWAP].T_world_cam, name="swapped")
    return InMemorySequence(frames=clean, name="clean"), InMemorySequence(frames=swapped, name="swapped")


@pytest.mark.parametrize("name,options", [
    ("posegraph", {}),
    ("rgbd", {"downsample": 2}),
])
def test_swapped_frame_flagged_and_rest_unharmed(sequences, name, options):
    clean, swapped = sequences
    gt = clean.gt_poses
    ref = create(name, **options).track(clean)
    traj = create(name, **options).track(swapped)
    flagged = dict(traj.unreliable)
    assert SWAP in flagged, flagged
    assert all(traj.valid[i] for i in range(SWAP + 1, N)), flagged  # tracking goes on from the next frame
    rest = [i for i in range(N) if i != SWAP]
    ate_clean = ate(gt[rest], ref.T_world_cam[rest], align="se3").rmse
    ate_swapped = ate(gt[rest], traj.T_world_cam[rest], align="se3").rmse
    assert ate_swapped <= 2 * ate_clean + 1e-4, (ate_swapped, ate_clean)
    # the flagged frame keeps a prediction near its neighbours, never an identity pose
    assert np.linalg.norm(traj.T_world_cam[SWAP][:3, 3] - traj.T_world_cam[SWAP - 1][:3, 3]) < 0.03
