"""Motion-gain calibration by view synthesis (adapt.pose.gain, SfMPoseSource(motion_gain="auto"))."""
import numpy as np
import pytest
import torch

from adapt.pose.data import pair_batch, prepare_frame
from adapt.pose.gain import chain, fit_motion_gain, span_loss_of_gain
from adapt.pose.losses import PoseLossConfig
from adapt.pose.network import pose_vec_to_mat
from adapt.pose.source import SfMPoseSource
from mvss_geo.errors import ConfigError
from mvss_geo.geometry import relative_pose
from mvss_geo.metrics.trajectory import ate
from sfm_helpers import ConstantPoseNet, plane_sequence

SIZE = (64, 48)


def _translation_sequence(n=8):
    return plane_sequence(n, step_m=0.05, step_rad=0.0)  # pure translation: the pose vector is [t, 0, 0, 0]


def _step_vector(seq):
    T = relative_pose(seq[0].T_world_cam, seq[1].T_world_cam)  # T_ref_tgt for target 0, reference 1
    return np.concatenate([T[:3, 3], np.zeros(3)])


@pytest.mark.parametrize("wrong", [0.8, 1.25])
def test_fit_recovers_the_inverse_of_a_wrong_motion_size(wrong):
    """Steps `wrong` x too long, chained and scored over 4-frame spans: the fitted gain undoes it."""
    seq = _translation_sequence()
    n = len(seq)
    frames = [prepare_frame(f, SIZE) for f in seq]
    spans = [(i, i + 4) for i in range(n - 4)]
    b = pair_batch([(frames[i], frames[j]) for i, j in spans])
    vec = torch.tensor(_step_vector(seq) * wrong, dtype=torch.float32).expand(n - 1, 6)
    loss_at = span_loss_of_gain(vec, None, "euler", list(range(n - 1)), spans, b["target"], b["ref"], b["depth_t"],
                                b["K"], PoseLossConfig(photometric="l1", use_exp=False))
    fit = fit_motion_gain(loss_at)
    assert not fit.at_edge
    assert abs(fit.gain * wrong - 1.0) < 0.02, fit.gain
    assert fit.loss.min() < 0.8 * fit.loss[np.argmin(np.abs(fit.grid - 1.0))]  # better than the motion as given
    poses = chain(pose_vec_to_mat(vec * fit.gain).double().numpy(), list(range(n - 1)))
    gt = [relative_pose(seq[i].T_world_cam, seq[0].T_world_cam) for i in range(n)]  # frame i in frame 0's camera
    np.testing.assert_allclose(poses[:, :3, 3], np.array(gt)[:, :3, 3], rtol=0.03, atol=1e-4)  # chained as track does


def test_auto_gain_in_track_shrinks_an_overshooting_network():
    seq = _translation_sequence(10)
    net = ConstantPoseNet(_step_vector(seq) * 1.25)
    gt = np.asarray(seq.gt_poses)
    plain = SfMPoseSource(net=net, size=SIZE, keyframe_stride=1).track(seq)
    src = SfMPoseSource(net=net, size=SIZE, keyframe_stride=1, motion_gain="auto")
    calibrated = src.track(seq)
    assert abs(src.motion_gain * 1.25 - 1.0) < 0.03, src.motion_gain
    e_plain, e_cal = ate(gt, plain.T_world_cam).stats.rmse, ate(gt, calibrated.T_world_cam).stats.rmse
    assert e_cal < 0.2 * e_plain, (e_plain, e_cal)
    fixed = SfMPoseSource(net=net, size=SIZE, keyframe_stride=1, motion_gain=0.8).track(seq)
    assert ate(gt, fixed.T_world_cam).stats.rmse < 0.2 * e_plain
    for bad in ("fast", 0, -1.0):
        with pytest.raises(ConfigError):
            SfMPoseSource(net=net, motion_gain=bad)
