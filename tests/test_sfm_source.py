"""The `sfm` pose source: registry entry point, forward-backward check, chaining; the baselines."""
import subprocess
import sys

import numpy as np
import pytest

from adapt.pose.checkpoint import save_checkpoint
from adapt.pose.network import PoseExpNet
from adapt.pose.source import SfMPoseSource
from mvss_geo.errors import ConfigError
from mvss_geo.geometry import relative_pose
from odometry import registry
from sfm_helpers import ConstantPoseNet, plane_sequence


def test_registry_finds_sfm_and_baselines_by_entry_point(tmp_path):
    assert {"sfm", "identity", "constvel"} <= set(registry.available())
    path = save_checkpoint(tmp_path / "w.pt", PoseExpNet(), config={"size": [64, 48]})
    src = registry.create("sfm", weights=str(path))
    assert isinstance(src, SfMPoseSource) and src.size == (64, 48)
    with pytest.raises(ConfigError, match="weights"):
        registry.create("sfm")  # neither weights nor net nor self-training: nothing would train the network
    fresh = registry.create("sfm", self_train_steps=1, size=[64, 48])  # a fresh network, trained on the sequence
    assert fresh.net.output_exp and fresh.size == (64, 48)


#: every SfMConfig option, none at its default
ALL_OPTIONS = {"size": "32x24", "max_translation_m": 0.1, "max_rotation_rad": 0.2, "keyframe_stride": 2,
               "batch_size": 4, "refine_steps": 1, "refine_lr": 1e-3, "self_train_steps": 1, "self_train_lr": 1e-4,
               "self_train_max_gap": 2, "photometric": "ssim", "seed": 3, "threads": 1}


def test_odometry_and_adaptation_take_one_option_set(tmp_path):
    """`odometry run --backend sfm -o` and `mvss adapt --pose sfm -o` build the same source from the same
    names, with SfMConfig's defaults (the checkpoint's size, loss and keyframe stride where it has them)."""
    from adapt.mvss.poses import build_pair_poses
    from adapt.pose.config import SfMConfig

    path = save_checkpoint(tmp_path / "w.pt", PoseExpNet(output_exp=False),
                           config={"size": [64, 48], "track": {"keyframe_stride": 3}})
    options = {"weights": str(path), **ALL_OPTIONS}
    assert sorted(options) == sorted(SfMConfig.option_names())
    assert set(SfMConfig.option_names()) <= set(registry.backend_options("sfm"))
    for src in (registry.create("sfm", **options), build_pair_poses("sfm", options=options).source):
        assert src.config == SfMConfig(**options) and src.config.size == (32, 24)
        assert (src.size, src.keyframe_stride, src.loss_config.photometric) == ((32, 24), 2, "ssim")
    odometry, adapted = registry.create("sfm", weights=str(path)), build_pair_poses("sfm", options={"weights": str(path)})
    for src in (odometry, adapted.source):
        assert src.config == SfMConfig(weights=str(path))
        assert (src.size, src.loss_config.photometric) == ((64, 48), "l1")
    # the checkpoint recommends its keyframe stride for itself; the adaptation tracks the adapted network at 8
    assert (odometry.keyframe_stride, adapted.source.keyframe_stride) == (3, 8)


def test_an_unknown_sfm_option_is_an_error_naming_it(tmp_path, capsys):
    """Both entry points, and the three command lines, stop on an option the source does not take."""
    import argparse

    from adapt.cli.adapt import add_adapt_options, config_from_args
    from adapt.cli.compare import add_arguments, build_config
    from adapt.mvss.poses import build_pair_poses
    from odometry.cli import main as odometry_main

    path = str(save_checkpoint(tmp_path / "w.pt", PoseExpNet(output_exp=False)))
    with pytest.raises(ConfigError, match="pretrain_steps.*self_train_steps"):  # the closest name is suggested
        build_pair_poses("sfm", options={"weights": path, "pretrain_steps": 5})
    with pytest.raises(ConfigError, match="pretrain_steps"):
        registry.create("sfm", weights=path, pretrain_steps=5)
    p = argparse.ArgumentParser()
    add_adapt_options(p)
    assert config_from_args(p.parse_args(["--pose", "sfm", "-o", "self_train_steps=5"])).pose_options == {
        "self_train_steps": 5}
    with pytest.raises(ConfigError, match="pretrain_steps"):
        config_from_args(p.parse_args(["--pose", "sfm", "-o", "pretrain_steps=5"]))
    c = argparse.ArgumentParser()
    add_arguments(c)
    assert build_config(c.parse_args(["--out", "x", "-o", "sfm:self_train_steps=5"])).pose_options == {
        "sfm": {"self_train_steps": 5}}
    with pytest.raises(ConfigError, match="pretrain_steps"):
        build_config(c.parse_args(["--out", "x", "-o", "sfm:pretrain_steps=5"]))
    assert odometry_main(["run", str(tmp_path / "no-sequence"), "--backend", "sfm", "-o", f"weights={path}",
                          "-o", "pretrain_steps=5", "--out", str(tmp_path / "t.txt"), "--no-progress"]) != 0
    assert "pretrain_steps" in capsys.readouterr().err   # stopped on the option, before reading the sequence


def test_self_training_covers_the_gap_the_pairs_are_asked_at(tmp_path):
    """The self-training's largest gap: the option, else the checkpoint's, widened to `pair_gap` (the
    adaptation's pairs, which a network estimates poorly beyond its training gaps)."""
    path = str(save_checkpoint(tmp_path / "w.pt", PoseExpNet(output_exp=False), config={"max_gap": 4}))
    src = registry.create("sfm", weights=path, self_train_steps=1)
    assert src.self_train_max_gap() == 4
    src.pair_gap = 10
    assert src.self_train_max_gap() == 10
    assert registry.create("sfm", weights=path, self_train_steps=1, self_train_max_gap=3).self_train_max_gap() == 3


def test_bad_sfm_option_values_are_errors():
    from adapt.pose.config import SfMConfig

    for bad in ({"size": "64"}, {"keyframe_stride": 0}, {"self_train_steps": -1}, {"photometric": "l2"},
                {"batch_size": "many"}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            SfMConfig.from_options(bad)
    assert SfMConfig(size=[64, 48]).size == SfMConfig(size="64x48").size == (64, 48)


def test_forward_backward_flags_an_inconsistent_pair():
    seq = plane_sequence(4)
    bad = SfMPoseSource(net=ConstantPoseNet([0.1, 0, 0, 0, 0, 0]), size=(64, 48))
    rel = bad.estimate(seq[0], seq[1])
    assert not rel.valid and "forward-backward" in rel.reason
    np.testing.assert_allclose(rel.T_b_a[:3, 3], [0.1, 0, 0], atol=1e-6)  # the estimate is kept, only flagged
    good = SfMPoseSource(net=ConstantPoseNet([0, 0, 0, 0, 0, 0]), size=(64, 48))
    assert good.estimate(seq[0], seq[1]).valid


def test_track_chains_and_flags_rather_than_hides():
    seq = plane_sequence(5)
    traj = SfMPoseSource(net=ConstantPoseNet([0.1, 0, 0, 0, 0, 0]), size=(64, 48), batch_size=2, keyframe_stride=1).track(seq)
    assert len(traj) == 5 and traj.valid[0] and not traj.valid[1:].any()
    assert all("forward-backward" in r for r in traj.reasons[1:])
    np.testing.assert_allclose(traj.T_world_cam[0], seq.gt_poses[0])
    # T_b_a = +0.1 m x each step, so the camera moves -0.1 m x per frame
    np.testing.assert_allclose(relative_pose(traj.T_world_cam[0], traj.T_world_cam[4])[:3, 3], [0.4, 0, 0], atol=1e-6)
    np.testing.assert_allclose(traj.T_world_cam[4][:3, 3] - traj.T_world_cam[0][:3, 3], [-0.4, 0, 0], atol=1e-6)


def test_baselines():
    seq = plane_sequence(5)
    ident = registry.create("identity").track(seq)
    assert np.allclose(ident.T_world_cam, seq.gt_poses[0])
    cv = registry.create("constvel").track(seq)
    np.testing.assert_allclose(cv.T_world_cam[1], seq.gt_poses[1], atol=1e-9)  # its velocity is the GT step 0->1
    est = registry.create("constvel")
    with pytest.raises(ConfigError):
        est.estimate(seq[0], seq[1])  # no velocity known yet


def test_odometry_import_stays_torch_free():
    code = ("import sys, odometry, odometry.registry as r; names = r.available(); r.create('identity'); "
            "assert 'sfm' in names; bad = [m for m in ('torch', 'adapt.pose.source') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_keyframe_tracking_registers_to_keyframes():
    seq = plane_sequence(7)
    src = SfMPoseSource(net=ConstantPoseNet([0.1, 0, 0, 0, 0, 0]), size=(64, 48), batch_size=4, keyframe_stride=3)
    traj = src.track(seq)
    # frames 1-3 hang off keyframe 0, 4-6 off keyframe 3: each is 0.1 m from its keyframe, keyframes chain
    x = traj.T_world_cam[:, 0, 3] - traj.T_world_cam[0, 0, 3]
    np.testing.assert_allclose(x, [0, -0.1, -0.1, -0.1, -0.2, -0.2, -0.2], atol=1e-6)
    with pytest.raises(ConfigError):
        SfMPoseSource(net=ConstantPoseNet([0] * 6), keyframe_stride=0)


def test_self_training_on_the_tracked_sequence(tmp_path):
    """self_train_steps: the network trains on the sequence before tracking it (no poses read), from the
    given weights on every call (same result twice), leaving the weights file as it was."""
    from adapt.pose.losses import PoseLossConfig
    from adapt.pose.train import PoseTrainConfig, train_pose
    from mvss_geo.metrics.trajectory import ate

    seq = plane_sequence(12, step_m=0.02, step_rad=0.005)
    cfg = PoseTrainConfig(size=(64, 48), steps=1, max_gap=2, output_exp=False, pivot="depth", symmetric=True,
                      loss=PoseLossConfig(photometric="ssim", use_exp=False), checkpoint_every=0)
    path = tmp_path / "w.pt"
    train_pose([plane_sequence(6, seed=3)], cfg, out=path)
    before = path.read_bytes()
    plain = SfMPoseSource(weights=str(path), keyframe_stride=1, threads=1).track(seq)
    src = SfMPoseSource(weights=str(path), keyframe_stride=1, self_train_steps=120, threads=1)
    first, second = src.track(seq), src.track(seq)
    assert path.read_bytes() == before
    assert first.ms_per_frame[0] > 10 * np.median(first.ms_per_frame)  # the training time is counted
    np.testing.assert_array_equal(first.T_world_cam, second.T_world_cam)
    gt = np.asarray(seq.gt_poses)
    e_plain, e_self = ate(gt, plain.T_world_cam).stats.rmse, ate(gt, first.T_world_cam).stats.rmse
    assert e_self < 0.5 * e_plain, (e_plain, e_self)
    with pytest.raises(ConfigError):
        SfMPoseSource(weights=str(path), self_train_steps=-1)


def test_self_training_uses_the_checkpoints_loss_with_a_cosine_decay(tmp_path, monkeypatch):
    """The self-training trains with the checkpoint's loss and a cosine-decayed learning rate."""
    import adapt.pose.train as train_module
    from adapt.pose.train import PoseTrainConfig, train_pose

    cfg = PoseTrainConfig(size=(64, 48), steps=1, max_gap=2, output_exp=False, checkpoint_every=0)
    path = tmp_path / "w.pt"
    train_pose([plane_sequence(6, seed=3)], cfg, out=path)
    seen = {}
    real = train_module.continue_training

    def spy(net, sequences, size, steps, loss, **kw):
        seen.update(loss=loss, **kw)
        return real(net, sequences, size, steps, loss, **kw)

    monkeypatch.setattr(train_module, "continue_training", spy)
    SfMPoseSource(weights=str(path), keyframe_stride=1, self_train_steps=2, threads=1).track(plane_sequence(6))
    assert seen["lr_schedule"] == "cosine" and seen["loss"].depth_weight == 0.0
