"""Pivot parameterisation of the pose vector, and PATH@START:END training ranges."""
import numpy as np
import pytest
import torch

from adapt.pose.checkpoint import load_pose_network, save_checkpoint
from adapt.pose.network import PoseExpNet, pivot_from_depth, pose_vec_to_mat
from adapt.pose.sequences import open_pose_sequence
from mvss_geo.errors import ConfigError


def test_pivot_rotates_about_the_pivot_point():
    vec = torch.tensor([[0.01, -0.02, 0.03, 0.1, -0.2, 0.05]], dtype=torch.float64)
    c = torch.tensor([[0.0, 0.0, 0.8]], dtype=torch.float64)
    T = pose_vec_to_mat(vec, "euler", c)[0]
    moved = T[:3, :3] @ c[0] + T[:3, 3]
    np.testing.assert_allclose(moved.numpy(), (c[0] + vec[0, :3]).numpy(), atol=1e-12)  # c -> c + t'
    np.testing.assert_allclose(T[:3, :3].numpy(), pose_vec_to_mat(vec, "euler")[0, :3, :3].numpy())
    np.testing.assert_allclose(pose_vec_to_mat(torch.zeros(1, 6), "euler", c.float())[0].numpy(), np.eye(4), atol=1e-7)


def test_pivot_from_depth_is_the_median_valid_depth_and_survives_a_checkpoint(tmp_path):
    d = torch.zeros(2, 1, 4, 4)
    d[0, 0, :2] = 2.0
    d[0, 0, 2, :3] = 1.0
    assert pivot_from_depth(d).tolist() == [[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]]  # no valid depth: 1 m
    net = PoseExpNet(pivot="depth")
    loaded, _ = load_pose_network(save_checkpoint(tmp_path / "p.pt", net))
    assert loaded.pivot == "depth"
    with pytest.raises(ValueError):
        PoseExpNet(pivot="centroid")


def test_frame_range_spec(make_7scenes):
    root = make_7scenes(numbers=range(6))
    seq = open_pose_sequence(f"{root}@2:5")
    assert len(seq) == 3
    np.testing.assert_allclose(seq.gt_poses[0][0, 3], 0.02)
    assert len(open_pose_sequence(f"{root}@4")) == 2
    with pytest.raises(ConfigError):
        open_pose_sequence(f"{root}@5:2")


def test_symmetric_output_is_negated_when_the_images_swap():
    torch.manual_seed(0)
    net = PoseExpNet(symmetric=True)
    a, b = torch.rand(2, 3, 48, 64) * 2 - 1, torch.rand(2, 3, 48, 64) * 2 - 1
    with torch.no_grad():
        p_ab, masks = net(a, b)
        p_ba, _ = net(b, a)
        p_aa, _ = net(a, a)
    torch.testing.assert_close(p_ab, -p_ba)
    assert float(p_ab.abs().max()) > 0 and [tuple(m.shape) for m in masks][0] == (2, 1, 48, 64)
    assert float(p_aa.abs().max()) == 0.0  # the same image twice: no motion


def test_cli_trains_symmetric_pivot_and_scores_a_held_out_sequence(tmp_path, monkeypatch):
    import json

    import adapt.pose.sequences as sequences
    from adapt.pose.checkpoint import load_checkpoint
    from adapt.cli import main
    from sfm_helpers import plane_sequence

    monkeypatch.setattr(sequences, "open_pose_sequences", lambda specs, max_frames=None: [plane_sequence(6)])
    monkeypatch.setattr(sequences, "open_pose_sequence", lambda spec, max_frames=None: plane_sequence(6, seed=int(spec)))
    small = ["--size", "64x48", "--batch-size", "2", "--max-gap", "2", "--symmetric", "--pivot", "depth"]
    out = tmp_path / "m.pt"
    assert main(["train-pose", "x", "--out", str(out), "--steps", "2", "--no-progress", "--no-exp", *small]) == 0
    state = load_checkpoint(out)
    assert state["net"]["symmetric"] and state["net"]["pivot"] == "depth" and state["config"]["symmetric"]
    png = tmp_path / "c.png"
    assert main(["pose-curve", "1", "--train", "2", "3", "--prefixes", "6,12", "--steps", "2", "--mode", "online",
                 "--no-exp", "--save-last", str(tmp_path / "last.pt"), "--out", str(png), *small]) == 0
    res = json.loads(png.with_suffix(".json").read_text())
    assert [p["frames"] for p in res["points"]] == [6, 12] and res["train_sequences"] == ["2", "3"]
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 4


def test_export_is_small_float16_and_sets_the_tracking_default(tmp_path):
    from adapt.pose.source import SfMPoseSource
    from adapt.cli import main

    torch.manual_seed(0)
    net = PoseExpNet(symmetric=True, pivot="depth")
    full = save_checkpoint(tmp_path / "full.pt", net, torch.optim.Adam(net.parameters()), 7, {"size": [64, 48]})
    small = tmp_path / "small.pt"
    assert main(["export-pose", str(full), str(small), "--note", "cmd", "--keyframe-stride", "3"]) == 0
    assert small.stat().st_size < full.stat().st_size / 2
    loaded, cfg = load_pose_network(small)
    assert cfg["note"] == "cmd" and loaded.symmetric and not loaded.output_exp
    x, y = torch.rand(1, 3, 48, 64) * 2 - 1, torch.rand(1, 3, 48, 64) * 2 - 1
    torch.testing.assert_close(loaded(x, y)[0], net(x, y)[0], atol=1e-4, rtol=1e-2)
    assert SfMPoseSource(weights=str(small)).keyframe_stride == 3
    assert SfMPoseSource(weights=str(small), keyframe_stride=1).keyframe_stride == 1
