"""End-to-end MVSS steps on a tiny 64x48 synthetic target scene: a step trains and logs; resume is exact."""
import copy

import json

import pytest

torch = pytest.importorskip("torch")

from adapt.losses import ucn_losses  # noqa: E402
from adapt.mvss.config import AdaptConfig  # noqa: E402
from adapt.mvss.pairs import sample_pairs, schedule  # noqa: E402
from adapt.mvss.trainer import adapt, read_log  # noqa: E402
from adapt.networks import build_network  # noqa: E402
from adapt.preprocess import frames_to_batch  # noqa: E402
from adapt.segmenter import Segmenter  # noqa: E402
from mvss_geo.errors import ConfigError  # noqa: E402

SIZE = (64, 48)


@pytest.fixture(scope="module")
def scene():
    from mvss_geo.synth import SynthConfig, render_sequence

    return render_sequence(SynthConfig.for_domain("target"), seed=1, frames=10, size=SIZE)


@pytest.fixture(scope="module")
def pretrained(scene):
    """A tiny network that already finds some objects (a few supervised steps on the scene's labels)."""
    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 16))
    batch = frames_to_batch(scene.frames[::3], SIZE)
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(15):
        intra, inter = ucn_losses(net(batch["rgb"], batch["xyz"]), batch["labels"], max_pixels=200, generator=gen)
        opt.zero_grad()
        (intra + inter).backward()
        opt.step()
    return net.state_dict()


def _segmenter(state) -> Segmenter:
    net = build_network("small", widths=(8, 16, 16, 16))
    net.load_state_dict(copy.deepcopy(state))
    return Segmenter(net, size=SIZE, max_shift_pixels=1000, num_seeds=30)


def test_pair_schedule():
    assert sample_pairs(15, gap=10) == [(0, 10), (1, 11), (2, 12), (3, 13), (4, 14)]
    assert sample_pairs(15, gap=10, stride=2) == [(0, 10), (2, 12), (4, 14)]
    assert sample_pairs(15, gap=10, max_pairs=2) == [(0, 10), (2, 12)]
    assert [(p.sequence, p.r) for p in schedule([12, 11], gap=10)] == [(0, 0), (0, 1), (1, 0)]
    with pytest.raises(ConfigError):
        sample_pairs(5, gap=0)
    mixed = [(p.sequence, p.r) for p in schedule([13, 11, 12], gap=10, order="interleaved")]
    assert mixed == [(0, 0), (1, 0), (2, 0), (0, 1), (2, 1), (0, 2)]
    with pytest.raises(ConfigError):
        schedule([12], gap=10, order="shuffled")


def test_adaptation_steps_train_and_log(scene, pretrained, tmp_path):
    seg = _segmenter(pretrained)
    before = [p.detach().clone() for p in seg.network.parameters()]
    cfg = AdaptConfig(pose="gt", gap=3, max_pairs_per_sequence=3, dense_anchors=32, dense_negatives=32)
    res = adapt([scene], seg, cfg, out_dir=tmp_path)
    recs = read_log(tmp_path / "log.jsonl")
    assert len(recs) == 3 == res.steps
    trained = [r for r in recs if r["losses"]]
    assert trained and res.trained == len(trained)
    assert set(trained[0]["losses"]) == {"intra", "intra_bg", "mvss", "dense"}
    assert all(r["matched"] >= 1 for r in trained)
    changed = sum(float((a - b).abs().sum()) for a, b in zip(before, seg.network.state_dict().values()))
    assert changed > 0
    assert (tmp_path / "checkpoint.pt").is_file() and (tmp_path / "summary.json").is_file()
    assert set(res.seconds) >= {"pose", "forward", "clustering", "association", "losses", "step"}
    # ablation: without the dense loss its term disappears from the log
    seg2 = _segmenter(pretrained)
    adapt([scene], seg2, cfg.replace(w_dense=0.0), out_dir=tmp_path / "nodense")
    assert all("dense" not in r["losses"] for r in read_log(tmp_path / "nodense" / "log.jsonl"))
    # the paper's method: no background term
    seg3 = _segmenter(pretrained)
    adapt([scene], seg3, AdaptConfig.paper(pose="gt", gap=3, max_pairs_per_sequence=2), out_dir=tmp_path / "paper")
    assert all(set(r["losses"]) <= {"intra", "mvss", "dense"} for r in read_log(tmp_path / "paper" / "log.jsonl"))


def test_repeated_step_on_one_pair_lowers_its_loss(scene, pretrained):
    """Training on the same pair again lowers that pair's loss (same pseudo-labels, same samples)."""
    from adapt.mvss.trainer import MVSSTrainer
    from adapt.mvss.pairs import FramePair
    from adapt.preprocess import frame_to_tensors

    seg = _segmenter(pretrained)
    cfg = AdaptConfig(pose="gt", gap=3, lr=1e-3, dense_anchors=32, dense_negatives=32)
    tr = MVSSTrainer(seg, cfg)
    tr.poses.prepare(0, scene)
    pair = FramePair(0, 5, 8)
    frames = (scene[5], scene[8])
    tensors = tuple(frame_to_tensors(f, SIZE) for f in frames)
    totals = []
    for _ in range(4):
        tr.step_index = 0  # same seeds every time
        totals.append(tr.train_pair(pair, scene, frames, tensors)["total"])
    assert totals[0] is not None and totals[-1] < totals[0]


def test_resume_gives_the_uninterrupted_result(scene, pretrained, tmp_path):
    cfg = AdaptConfig(pose="gt", gap=3, max_pairs_per_sequence=4, checkpoint_every=2,
                      dense_anchors=32, dense_negatives=32, seed=3)
    full = _segmenter(pretrained)
    adapt([scene], full, cfg, out_dir=tmp_path / "full")
    part = _segmenter(pretrained)
    adapt([scene], part, cfg, out_dir=tmp_path / "part", stop_after=2)  # "interrupted" after 2 steps
    again = _segmenter(pretrained)  # a fresh process would start from the shipped weights
    first = json.loads((tmp_path / "part" / "summary.json").read_text())
    res = adapt([scene], again, cfg, out_dir=tmp_path / "part")
    assert res.steps == 4
    # the speed of a resumed pass counts the time of both calls
    assert res.wall_seconds > first["wall_seconds"] > 0
    assert res.seconds["step"] > first["seconds_by_stage"]["step"]
    for a, b in zip(full.network.state_dict().values(), again.network.state_dict().values()):
        assert torch.equal(a, b)
    strip = lambda recs: [{k: v for k, v in r.items() if k != "seconds"} for r in recs]  # noqa: E731
    assert strip(read_log(tmp_path / "full" / "log.jsonl")) == strip(read_log(tmp_path / "part" / "log.jsonl"))
    # a resumed pass over several scenes reports the trajectories of the ones finished before it too
    two = cfg.replace(max_pairs_per_sequence=2)
    adapt([scene, scene], _segmenter(pretrained), two, out_dir=tmp_path / "two", stop_after=2)
    assert set(adapt([scene, scene], _segmenter(pretrained), two, out_dir=tmp_path / "two").trajectories) == {0, 1}
    # resuming with other options is refused
    with pytest.raises(ConfigError, match="other options"):
        adapt([scene], _segmenter(pretrained), cfg.replace(lr=1e-2), out_dir=tmp_path / "part")


def test_sfm_pose_is_trained_jointly(scene, pretrained, tmp_path):
    seg = _segmenter(pretrained)
    cfg = AdaptConfig(pose="sfm", pose_options={"size": [64, 48]}, gap=3, max_pairs_per_sequence=2,
                      dense_anchors=32, dense_negatives=32)
    res = adapt([scene], seg, cfg, out_dir=tmp_path)
    recs = read_log(tmp_path / "log.jsonl")
    assert all("pose" in r["losses"] for r in recs)
    before = res.poses.net.state_dict()
    fresh = type(res.poses)(options={"size": [64, 48]})  # same seed: the untrained network
    assert any(not torch.equal(a, b) for a, b in zip(before.values(), fresh.net.state_dict().values()))


def test_sfm_provider_takes_size_loss_and_weights_from_an_exported_checkpoint(scene, tmp_path):
    """An `mvss export-pose` file (no mask decoder, its own size and loss) plugs into `--pose sfm`: the
    joint L_pose runs without the decoder, and pretraining starts from the checkpoint's weights."""
    from adapt.mvss.sfm import SfMPairPoses
    from adapt.pose import PoseExpNet, PoseLossConfig, TrainConfig
    from adapt.pose.checkpoint import export_weights, save_checkpoint

    torch.manual_seed(3)
    net = PoseExpNet(n_refs=1, output_exp=True, rotation="euler", pivot="depth", symmetric=True)
    cfg = TrainConfig(size=(64, 48), pivot="depth", symmetric=True, output_exp=False,
                      loss=PoseLossConfig(photometric="ssim", use_exp=False, auto_mask=True))
    save_checkpoint(tmp_path / "full.pt", net, config=cfg.to_dict())
    export_weights(tmp_path / "full.pt", tmp_path / "small.pt")
    prov = SfMPairPoses(options={"weights": str(tmp_path / "small.pt")})
    assert prov.source.size == (64, 48)
    assert (prov.loss_cfg.photometric, prov.loss_cfg.use_exp, prov.loss_cfg.auto_mask) == ("ssim", False, True)
    loss = prov.pose_loss(scene.frames[0], scene.frames[2])
    assert torch.isfinite(loss) and loss.requires_grad
    start = {k: v.clone() for k, v in prov.net.state_dict().items()}
    prov.pretrain_steps = 2
    prov.prepare(0, scene)
    after = prov.net.state_dict()
    # moved by two small Adam steps from the loaded weights, not re-initialised
    diffs = [float((after[k] - start[k]).abs().max()) for k in start if start[k].is_floating_point()]
    assert 0 < max(diffs) < 0.05


def test_geometric_provider_skips_pairs_over_unreliable_frames(scene, pretrained, tmp_path):
    """A tracked trajectory with one unreliable frame: every pair spanning it is skipped and counted;
    the fb check re-registers the pair (here: a fake backend that answers with gt, so it passes)."""
    import numpy as np

    from mvss_geo.geometry import relative_pose
    from odometry.base import PoseSource, RelativePose, Trajectory
    from odometry.registry import register

    @register("fake-gt-test")
    class FakeGT(PoseSource):
        calls = 0

        def estimate(self, frame_a, frame_b, init_T_b_a=None):
            FakeGT.calls += 1
            return RelativePose(relative_pose(frame_a.T_world_cam, frame_b.T_world_cam))

        def track(self, sequence, progress=False):
            valid = np.ones(len(sequence), bool)
            valid[4] = False
            return Trajectory(sequence.gt_poses, sequence.timestamps, valid,
                              ["lost" if not v else "" for v in valid])

    cfg = AdaptConfig(pose="fake-gt-test", gap=3, dense_anchors=16, dense_negatives=16)
    res = adapt([scene], _segmenter(pretrained), cfg.replace(max_pairs_per_sequence=None), out_dir=tmp_path / "a")
    recs = read_log(tmp_path / "a" / "log.jsonl")
    spanning = [r for r in recs if r["r"] <= 4 <= r["t"]]
    assert res.skipped_pose == len(spanning) == 4
    assert all(not r["pose_valid"] and "lost" in r["skipped"] for r in spanning)
    assert recs[-1]["skipped_pose_so_far"] == 4
    FakeGT.calls = 0
    res = adapt([scene], _segmenter(pretrained), cfg.replace(pose_check="fb", max_pairs_per_sequence=2),
                out_dir=tmp_path / "b")
    assert FakeGT.calls == 4 and res.skipped_pose == 0  # forward + backward for each of the 2 pairs


def test_geometric_pseudo_labels_train_on_the_views_own_depth_segments(scene, pretrained, tmp_path):
    from adapt.mvss.pseudo import geometric_pseudo_labels

    frame = scene.frames[0]
    batch = frames_to_batch([frame], SIZE)
    lab = geometric_pseudo_labels(batch["xyz"][0, 2].numpy(), batch["K"][0])
    assert lab.shape == (SIZE[1], SIZE[0]) and lab.max() >= 1      # the rendered objects stand on the table
    assert set(lab[batch["valid"][0].numpy() == 0].tolist()) <= {0}  # no depth, no object
    seg = _segmenter(pretrained)
    cfg = AdaptConfig(pose="gt", gap=3, max_pairs_per_sequence=2, dense_anchors=16, dense_negatives=16,
                      pseudo_labels="geometric")
    res = adapt([scene], seg, cfg, out_dir=tmp_path)
    assert res.trained >= 1 and all(r["matched"] >= 1 for r in read_log(tmp_path / "log.jsonl") if r["losses"])
    # the diagnostic ceiling trains on the ground truth, and says so when there is none
    res = adapt([scene], _segmenter(pretrained), cfg.replace(pseudo_labels="oracle"), out_dir=tmp_path / "oracle")
    assert res.trained >= 1
    with pytest.raises(ConfigError, match="pseudo_labels"):
        AdaptConfig(pseudo_labels="teacher")


def test_ema_teacher_follows_the_network_and_resumes_exactly(scene, pretrained, tmp_path):
    """Mean teacher: after one step teacher = m * before + (1 - m) * network; its state is checkpointed."""
    from adapt.mvss.pairs import FramePair
    from adapt.mvss.trainer import MVSSTrainer
    from adapt.preprocess import frame_to_tensors

    cfg = AdaptConfig(pose="gt", gap=3, lr=1e-3, dense_anchors=32, dense_negatives=32, ema_teacher=0.75,
                      w_intra_background=1.0, dense_background_anchors=True, mvss_background_pair=True)
    tr = MVSSTrainer(_segmenter(pretrained), cfg)
    tr.poses.prepare(0, scene)
    frames = (scene[5], scene[8])
    rec = tr.train_pair(FramePair(0, 5, 8), scene, frames, tuple(frame_to_tensors(f, SIZE) for f in frames))
    assert set(rec["losses"]) == {"intra", "intra_bg", "mvss", "dense"}
    net, teacher = tr.network.state_dict(), tr.teacher.state_dict()
    for k, before in pretrained.items():
        if before.dtype.is_floating_point:
            assert torch.allclose(teacher[k], 0.75 * before + 0.25 * net[k], atol=1e-6)
    assert any(not torch.equal(teacher[k], net[k]) for k in net)
    # resume mid-run (teacher included) gives the uninterrupted run's weights
    cfg = cfg.replace(max_pairs_per_sequence=4, checkpoint_every=2, lr=1e-4)
    full = _segmenter(pretrained)
    adapt([scene], full, cfg, out_dir=tmp_path / "full")
    adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path / "part", stop_after=2)
    again = _segmenter(pretrained)
    adapt([scene], again, cfg, out_dir=tmp_path / "part")
    for a, b in zip(full.network.state_dict().values(), again.network.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ConfigError, match="ema_teacher"):
        AdaptConfig(ema_teacher=-0.1)


def test_frozen_teacher_keeps_the_pretrained_network(scene, pretrained):
    """ema_teacher=1: pseudo-labels always come from the network as it was before adapting."""
    from adapt.mvss.pairs import FramePair
    from adapt.mvss.trainer import MVSSTrainer
    from adapt.preprocess import frame_to_tensors

    cfg = AdaptConfig(pose="gt", gap=3, lr=1e-3, dense_anchors=32, dense_negatives=32, ema_teacher=1.0)
    tr = MVSSTrainer(_segmenter(pretrained), cfg)
    tr.poses.prepare(0, scene)
    for r, t in ((5, 8), (6, 9)):
        frames = (scene[r], scene[t])
        tr.train_pair(FramePair(0, r, t), scene, frames, tuple(frame_to_tensors(f, SIZE) for f in frames))
    teacher, net = tr.teacher.state_dict(), tr.network.state_dict()
    assert all(torch.equal(teacher[k], v) for k, v in pretrained.items())
    assert any(not torch.equal(net[k], v) for k, v in pretrained.items())
    with pytest.raises(ConfigError, match="ema_teacher"):
        AdaptConfig(ema_teacher=1.5)


def test_background_weight_follows_the_table_share(scene, pretrained, tmp_path):
    cfg = AdaptConfig(pose="gt", gap=3, max_pairs_per_sequence=2, dense_anchors=16, dense_negatives=16,
                      background_intra_full_share=2.0)  # unreachable: the weight is scaled by share / 2
    adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path)
    trained = [r for r in read_log(tmp_path / "log.jsonl") if r["losses"]]
    assert trained
    for r in trained:
        assert 0 < r["plane_share"] <= 1
        l = r["losses"]
        expected = (cfg.w_intra * l["intra"] + cfg.w_intra_background * r["plane_share"] / 2.0 * l["intra_bg"]
                    + cfg.w_mvss * l["mvss"] + cfg.w_dense * l["dense"])
        assert abs(r["total"] - expected) < 1e-3 * max(1.0, abs(expected))


def test_falling_object_count_is_reported_once(pretrained, caplog):
    """The long-pass collapse (fewer and fewer pseudo-label objects) is logged, and kept in the summary."""
    import logging

    from adapt.mvss.trainer import OBJECTS_WINDOW, MVSSTrainer

    tr = MVSSTrainer(_segmenter(pretrained), AdaptConfig(pose="gt"))
    for _ in range(OBJECTS_WINDOW):
        tr._watch_objects(6.0)
    for _ in range(OBJECTS_WINDOW // 2):
        tr._watch_objects(5.0)  # natural variation: no warning
    assert not tr.result.collapse_warned
    with caplog.at_level(logging.WARNING, logger="adapt.mvss.trainer"):
        for _ in range(3 * OBJECTS_WINDOW):
            tr._watch_objects(1.0)
    assert tr.result.collapse_warned
    assert sum("collapsing" in r.getMessage() for r in caplog.records) == 1
    d = tr.result.as_dict()
    assert d["objects_per_view_early"] == 6.0 and d["objects_per_view_recent"] < 3.0
