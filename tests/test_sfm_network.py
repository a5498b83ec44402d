"""PoseExpNet shapes and pose-vector conventions."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from adapt.pose.network import PoseExpNet, pose_vec_to_mat


def test_output_shapes_and_ranges():
    torch.manual_seed(0)
    net = PoseExpNet()
    with torch.no_grad():
        pose, masks = net(torch.rand(2, 3, 48, 64) * 2 - 1, torch.rand(2, 3, 48, 64) * 2 - 1)
    assert pose.shape == (2, 1, 6)
    assert [tuple(m.shape) for m in masks] == [(2, 1, 48, 64), (2, 1, 24, 32), (2, 1, 12, 16), (2, 1, 6, 8)]
    assert all(float(m.min()) > 0 and float(m.max()) < 1 for m in masks)
    assert float(pose.abs().max()) < 0.5  # the 0.01 output scaling keeps initial poses small


def test_odd_sizes_and_no_decoder():
    net = PoseExpNet(n_refs=2, output_exp=False)
    pose, masks = net(torch.zeros(1, 3, 50, 70), torch.zeros(1, 6, 50, 70))
    assert pose.shape == (1, 2, 6) and masks == []
    net = PoseExpNet()
    _, masks = net(torch.zeros(1, 3, 50, 70), torch.zeros(1, 3, 50, 70))
    assert [tuple(m.shape[-2:]) for m in masks] == [(50, 70), (25, 35), (13, 18), (7, 9)]


def test_euler_is_rx_ry_rz_and_axisangle_is_rotvec():
    rng = np.random.default_rng(1)
    vec = rng.normal(scale=0.4, size=(5, 6))
    T = pose_vec_to_mat(torch.tensor(vec), "euler").numpy()
    R_ref = Rotation.from_euler("XYZ", vec[:, 3:]).as_matrix()  # intrinsic XYZ = Rx @ Ry @ Rz
    np.testing.assert_allclose(T[:, :3, :3], R_ref, atol=1e-9)
    np.testing.assert_allclose(T[:, :3, 3], vec[:, :3])
    T = pose_vec_to_mat(torch.tensor(vec), "axisangle").numpy()
    np.testing.assert_allclose(T[:, :3, :3], Rotation.from_rotvec(vec[:, 3:]).as_matrix(), atol=1e-9)
    T0 = pose_vec_to_mat(torch.zeros(1, 6), "axisangle").numpy()[0]
    np.testing.assert_allclose(T0, np.eye(4))


def test_rejects_unknown_rotation():
    with pytest.raises(ValueError):
        PoseExpNet(rotation="quaternion")
