"""L_pose: the warp with the true pose explains the target, identity warps, masking, and learning."""
import numpy as np
import pytest
import torch

from adapt.pose.data import pair_batch, prepare_frame
from adapt.pose.losses import PoseLossConfig, depth_consistency_loss, photometric_loss, pose_loss
from adapt.pose.network import PoseExpNet, pose_vec_to_mat
from adapt.pose.refine import refine_pose_vectors
from mvss_geo.geometry import backproject, project, relative_pose, scale_motion
from sfm_helpers import plane_sequence

SIZE = (64, 48)


def _pair(i=0, j=5, **kw):
    seq = plane_sequence(8, step_m=0.02, step_rad=0.02, **kw)
    ft, fr = seq[i], seq[j]
    b = pair_batch([(prepare_frame(ft, SIZE), prepare_frame(fr, SIZE))])
    T_r_t = torch.tensor(relative_pose(ft.T_world_cam, fr.T_world_cam), dtype=torch.float32)[None]
    return b, T_r_t


def _project(depth, K, T):
    """Target pixels moved into the reference image by T_ref_tgt: H x W x 2."""
    xyz = backproject(depth, K) @ T[:3, :3].T + T[:3, 3]
    u, v, _ = project(xyz, K)
    return np.stack([u, v], -1)


def _photo(b, T, **cfg):
    return photometric_loss(b["target"], b["ref"], b["depth_t"], b["K"], T, None, PoseLossConfig(**cfg))


def test_true_pose_explains_the_target():
    b, T = _pair()
    for kind in ("l1", "ssim"):
        true_full, stats = _photo(b, T, photometric=kind, scales=1)
        ident_full, _ = _photo(b, torch.eye(4)[None], photometric=kind, scales=1)
        inverse, _ = _photo(b, torch.linalg.inv(T), photometric=kind, scales=1)
        assert float(true_full) < (0.005 if kind == "l1" else 0.03), kind
        assert float(true_full) < 0.1 * float(ident_full), kind
        assert float(inverse) > 10 * float(true_full), kind  # the direction of the pose matters
        assert 0.5 < stats["valid"] < 1.0  # part of the target is out of the reference's view
        true_ms, _ = _photo(b, T, photometric=kind, scales=4)
        ident_ms, _ = _photo(b, torch.eye(4)[None], photometric=kind, scales=4)
        assert float(true_ms) < 0.2 * float(ident_ms), kind


def test_identity_warp_of_the_same_frame_is_zero_and_invalid_depth_is_masked():
    b, _ = _pair(0, 0)
    loss, stats = _photo(b, torch.eye(4)[None], scales=4)
    assert float(loss) < 1e-5 and stats["valid"] == 1.0
    b["depth_t"][..., :, : SIZE[0] // 2] = 0  # left half without depth
    b["ref"][..., :, : SIZE[0] // 2] = 0.0  # ... and with a wrong reference there: must not count
    loss, stats = _photo(b, torch.eye(4)[None], scales=1)
    assert float(loss) < 1e-5 and abs(stats["valid"] - 0.5) < 1e-6


def test_auto_mask_drops_pixels_the_identity_explains():
    b, T = _pair()
    _, with_mask = _photo(b, torch.eye(4)[None], auto_mask=True, scales=1)
    assert with_mask["valid"] == 0.0  # with the identity pose every pixel is "static": nothing is left


def test_photometric_refinement_recovers_the_true_pose():
    """Descending the loss over the 6 pose parameters (adapt.pose.refine) from the identity finds the
    true pose: the warp, its direction and its gradient agree."""
    b, T = _pair()
    vec = refine_pose_vectors(torch.zeros(1, 6), b["target"], b["ref"], b["depth_t"], b["K"], steps=100, lr=0.01)
    # on a plane, x-translation and y-rotation nearly trade off: compare the pixel motion they induce
    depth, K = b["depth_t"][0, 0].numpy(), b["K"][0].numpy().astype(np.float64)
    flow_err = np.linalg.norm(_project(depth, K, pose_vec_to_mat(vec)[0].numpy()) - _project(depth, K, T[0].numpy()), axis=-1)
    flow_id = np.linalg.norm(_project(depth, K, np.eye(4)) - _project(depth, K, T[0].numpy()), axis=-1)
    assert np.median(flow_err) < 0.5 and np.median(flow_id) > 5  # pixels
    loss_est, _ = _photo(b, pose_vec_to_mat(vec), scales=1)
    loss_id, _ = _photo(b, torch.eye(4)[None], scales=1)
    assert float(loss_est) < 0.2 * float(loss_id)


def test_loss_decreases_over_a_few_steps():
    torch.manual_seed(0)
    b, _ = _pair()
    net = PoseExpNet()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        out = pose_loss(net, b["target"], b["ref"], b["depth_t"], b["K"])
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3])
    assert set(out.stats) >= {"photo", "reg", "valid", "mask"}


def _depth_term(b, T, **cfg):
    return float(depth_consistency_loss(b["depth_t"], b["depth_r"], b["K"], T, PoseLossConfig(**cfg)))


def test_depth_consistency_is_zero_at_the_true_pose_and_grows_with_a_wrong_size():
    """The target's points moved by the true pose land at the reference's own depth; a motion 20 %
    too long or too short, its inverse or the identity does not."""
    b, T = _pair()
    true = _depth_term(b, T, scales=1)
    assert true < 2e-4
    for wrong in (scale_motion(T[0].numpy(), 0.8), scale_motion(T[0].numpy(), 1.2), np.linalg.inv(T[0].numpy()),
                  np.eye(4)):
        assert _depth_term(b, torch.tensor(wrong, dtype=torch.float32)[None], scales=1) > 5 * true + 1e-3
    b["depth_r"][:] = 0  # no reference depth: nothing to compare, no loss
    assert _depth_term(b, T, scales=4) == 0.0


def test_pose_loss_with_depth_weight_needs_and_uses_the_reference_depth():
    torch.manual_seed(0)
    b, _ = _pair()
    net = PoseExpNet(output_exp=False)
    cfg = PoseLossConfig(use_exp=False, depth_weight=10.0)
    with pytest.raises(ValueError, match="depth_r"):
        pose_loss(net, b["target"], b["ref"], b["depth_t"], b["K"], cfg)
    out = pose_loss(net, b["target"], b["ref"], b["depth_t"], b["K"], cfg, b["depth_r"])
    plain = pose_loss(net, b["target"], b["ref"], b["depth_t"], b["K"], PoseLossConfig(use_exp=False))
    assert out.stats["depth"] > 0
    assert abs(float(out.loss.detach()) - float(plain.loss.detach()) - 10.0 * out.stats["depth"]) < 1e-5
    with pytest.raises(ValueError, match="depth_weight"):
        PoseLossConfig(depth_weight=-1)
