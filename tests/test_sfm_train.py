"""Training: checkpoint round trip, resume determinism, option checks, the CLI."""
import pytest
import torch

from adapt.pose.checkpoint import load_checkpoint, load_pose_network, save_checkpoint
from adapt.pose.network import PoseExpNet
from adapt.pose.train import PoseTrainConfig, train_pose
from mvss_geo.errors import ConfigError, DataError
from sfm_helpers import plane_sequence


def _cfg(**kw):
    return PoseTrainConfig(**{"size": (64, 48), "steps": 4, "batch_size": 2, "max_gap": 2, "checkpoint_every": 2, **kw})


def _same_weights(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(3)
    net = PoseExpNet(rotation="axisangle")
    path = save_checkpoint(tmp_path / "p.pt", net, step=7, config={"size": [64, 48]})
    loaded, cfg = load_pose_network(path)
    assert loaded.rotation == "axisangle" and cfg == {"size": [64, 48]} and _same_weights(net, loaded)
    x = torch.rand(1, 3, 48, 64)
    torch.testing.assert_close(net(x, x)[0], loaded(x, x)[0])
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file behind


def test_bad_checkpoints_are_named(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ConfigError, match="other.pt"):
        load_checkpoint(tmp_path / "other.pt")


def test_resume_replays_the_same_training(tmp_path):
    seq = plane_sequence(6)
    straight = train_pose([seq], _cfg(), out=tmp_path / "a.pt")
    train_pose([seq], _cfg(steps=2), out=tmp_path / "b.pt")
    resumed = train_pose([seq], _cfg(), out=tmp_path / "b.pt", resume=True)
    assert straight.step == resumed.step == 4
    assert _same_weights(straight.net, resumed.net)
    assert load_checkpoint(tmp_path / "b.pt")["step"] == 4
    other_seed = train_pose([seq], _cfg(seed=1))
    assert not _same_weights(straight.net, other_seed.net)


def test_resume_with_other_options_is_refused(tmp_path):
    seq = plane_sequence(6)
    train_pose([seq], _cfg(steps=2), out=tmp_path / "c.pt")
    with pytest.raises(ConfigError, match="batch_size"):
        train_pose([seq], _cfg(batch_size=3), out=tmp_path / "c.pt", resume=True)


def test_too_short_sequence_is_an_error():
    with pytest.raises(DataError, match="no training pairs"):
        train_pose([plane_sequence(2)], _cfg(min_gap=3, max_gap=3))


def test_cli_trains_and_resumes(tmp_path, monkeypatch, capsys):
    import adapt.pose.sequences as sequences
    from adapt.cli import main

    monkeypatch.setattr(sequences, "open_pose_sequences", lambda specs, max_frames=None: [plane_sequence(6)])
    out = tmp_path / "cli.pt"
    args = ["train-pose", "fake", "--out", str(out), "--size", "64x48", "--batch-size", "2", "--max-gap", "2",
            "--no-progress"]
    assert main(args + ["--steps", "2"]) == 0
    assert main(args + ["--steps", "3", "--resume"]) == 0
    assert load_checkpoint(out)["step"] == 3
    assert "wrote" in capsys.readouterr().out
    other = tmp_path / "cli_cos.pt"
    assert main(args[:3] + [str(other)] + args[4:] + ["--steps", "2", "--lr-schedule", "cosine",
                                                     "--depth-weight", "5"]) == 0
    saved = load_checkpoint(other)["config"]
    assert saved["lr_schedule"] == "cosine" and saved["loss"]["depth_weight"] == 5.0


def test_pose_curve_cli_writes_png_and_json(tmp_path, monkeypatch):
    import json

    import adapt.pose.sequences as sequences
    from adapt.cli import main

    monkeypatch.setattr(sequences, "open_pose_sequence", lambda spec, max_frames=None: plane_sequence(6))
    out = tmp_path / "curve.png"
    assert main(["pose-curve", "fake", "--prefixes", "3,6", "--steps", "2", "--size", "64x48", "--batch-size", "2",
                 "--max-gap", "2", "--mode", "online", "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    assert [p["frames"] for p in res["points"]] == [3, 6] and [p["steps"] for p in res["points"]] == [2, 4]
    assert res["identity_ate_m"] > 0 and all(p["ate_m"] >= 0 for p in res["points"])
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_cosine_schedule_decays_to_zero_and_is_used():
    cfg = _cfg(lr=1e-3, steps=10, lr_schedule="cosine")
    assert cfg.lr_at(0) == pytest.approx(1e-3) and cfg.lr_at(5) == pytest.approx(5e-4) and cfg.lr_at(10) == 0.0
    assert _cfg(lr=1e-3).lr_at(7) == 1e-3  # constant: SfMLearner's
    result = train_pose([plane_sequence(6)], _cfg(lr=1e-3, lr_schedule="cosine"))
    last_lr = PoseTrainConfig(steps=4, lr=1e-3, lr_schedule="cosine").lr_at(3)  # the 4th (last) step's
    assert result.optimizer_state["param_groups"][0]["lr"] == pytest.approx(last_lr)
    with pytest.raises(ConfigError, match="lr_schedule"):
        _cfg(lr_schedule="step")
