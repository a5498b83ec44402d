"""L_pose: the warp with the true pose explains the target, identity warps, masking, and learning."""
import numpy as np
import torch

from adapt.pose.data import pair_batch, prepare_frame
from adapt.pose.losses import PoseLossConfig, photometric_loss, pose_loss
from adapt.pose.network import PoseExpNet, pose_vec_to_mat
from mvss_geo.geometry import relative_pose
from sfm_helpers import plane_sequence

SIZE = (64, 48)


def _pair(i=0, j=5, **kw):
    seq = plane_sequence(8, step_m=0.02, step_rad=0.02, **kw)
    ft, fr = seq[i], seq[j]
    b = pair_batch([(prepare_frame(ft, SIZE), prepare_frame(fr, SIZE))])
    T_r_t = torch.tensor(relative_pose(ft.T_world_cam, fr.T_world_cam), dtype=torch.float32)[None]
    return b, T_r_t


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


def test_gradient_descent_on_the_pose_recovers_the_true_pose():
    b, T = _pair()
    vec = torch.zeros(1, 6, requires_grad=True)
    opt = torch.optim.Adam([vec], lr=0.01)
    for _ in range(100):
        loss, _ = _photo(b, pose_vec_to_mat(vec), scales=4)
        opt.zero_grad()
        loss.backward()
        opt.step()
    est = pose_vec_to_mat(vec.detach())[0].numpy()
    assert np.linalg.norm(est[:3, 3] - T[0, :3, 3].numpy()) < 0.3 * np.linalg.norm(T[0, :3, 3].numpy())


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
        losses.append(float(out.loss))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3])
    assert set(out.stats) >= {"photo", "reg", "valid", "mask"}
