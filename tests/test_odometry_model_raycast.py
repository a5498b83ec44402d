"""The `model` backend's raycast shows the fused surface where the input depth put it.

Open3D 0.20 raycasts a TSDF half a voxel away (per world axis) from where it integrated it;
ModelTracking renders from a camera moved by `raycast_offset_voxels` to compensate.
"""
from __future__ import annotations

import numpy as np
import pytest

from odometry.model import ModelTracking
from odometry_helpers import small_frame


@pytest.fixture(scope="module")
def frame(shared_data):
    from mvss_geo.datasets import open_sequence

    return small_frame(open_sequence(shared_data / "7scenes-redkitchen"), 0, 2)


def raycast_minus_input_median(frame, offset: float, voxel: float) -> float:
    src = ModelTracking(voxel_size=voxel, raycast_offset_voxels=offset)
    src.open3d_threads = 1
    depth, rendered = src.fused_raycast_depth(frame, frame.T_world_cam)
    ok = (depth > 0) & (rendered > 0)
    assert ok.mean() > 0.5
    return float(np.median((rendered - depth)[ok]))


@pytest.mark.parametrize("voxel", [0.01, 0.02])
def test_raycast_is_unbiased_with_the_half_voxel_compensation(frame, voxel):
    assert abs(raycast_minus_input_median(frame, 0.5, voxel)) < 0.15 * voxel


def test_open3d_raycast_alone_is_biased_by_about_half_a_voxel(frame):
    # documents why the compensation exists; if Open3D fixes it this fails and the default must go to 0
    bias = raycast_minus_input_median(frame, 0.0, 0.02)
    assert 0.2 * 0.02 < bias < 0.9 * 0.02
