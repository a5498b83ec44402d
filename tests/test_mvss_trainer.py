"""MVSS adaptation on a tiny 64x48 synthetic target scene: schedule, steps, teachers, resume, bad input."""
import copy
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from adapt.mvss.config import AdaptConfig  # noqa: E402
from adapt.mvss.pairs import FramePair, PairSchedule, all_pairs, sample_pairs  # noqa: E402
from adapt.mvss.trainer import MVSSTrainer, NothingTrainedError, adapt, learning_rate, read_log  # noqa: E402
from adapt.networks import build_network  # noqa: E402
from adapt.preprocess import frames_to_batch  # noqa: E402
from adapt.segmenter import Segmenter  # noqa: E402
from mvss_geo.errors import ConfigError  # noqa: E402

SIZE = (64, 48)
#: small losses, per-frame network pseudo-labels of a frozen teacher: the cheapest real configuration
FAST = dict(pose="gt", gap=3, dense_anchors=32, dense_negatives=32, pseudo_labels="network", pairs_per_step=2,
            warmup_steps=2, replay_images=0)


@pytest.fixture(scope="module")
def scene():
    from mvss_geo.synth import SynthConfig, render_sequence

    return render_sequence(SynthConfig.for_domain("target"), seed=1, frames=10, size=SIZE)


@pytest.fixture(scope="module")
def pretrained(scene):
    """A tiny network that already finds some objects (a few supervised steps on the scene's labels)."""
    from conftest import tiny_pretrained_state

    return tiny_pretrained_state(scene, SIZE)


def _segmenter(state) -> Segmenter:
    net = build_network("small", widths=(8, 16, 16, 16))
    net.load_state_dict(copy.deepcopy(state))
    return Segmenter(net, size=SIZE, max_shift_pixels=1000, num_seeds=30)


def _weights_equal(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.network.state_dict().values(), b.network.state_dict().values()))


def test_pair_sampling_and_schedules():
    assert sample_pairs(15, gap=10) == [(0, 10), (1, 11), (2, 12), (3, 13), (4, 14)]
    assert sample_pairs(15, gap=10, stride=2) == [(0, 10), (2, 12), (4, 14)]
    assert sample_pairs(15, gap=10, max_pairs=2) == [(0, 10), (2, 12)]
    with pytest.raises(ConfigError):
        sample_pairs(5, gap=0)
    pairs = all_pairs([13, 11, 12], gap=10)
    assert [(p.sequence, p.r) for p in pairs] == [(0, 0), (0, 1), (0, 2), (1, 0), (2, 0), (2, 1)]
    paper = PairSchedule(pairs, "paper", 1)
    assert len(paper) == 6 and [paper.step(k)[0] for k in range(6)] == pairs
    sh = PairSchedule(pairs, "shuffled", pairs_per_step=4, epochs=2, seed=5)
    assert len(sh) == 3
    seen = [p for k in range(3) for p in sh.step(k)]
    assert sorted(map(tuple, map(lambda p: (p.sequence, p.r), seen[:6]))) == sorted((p.sequence, p.r) for p in pairs)
    assert seen[:6] != pairs and seen[:6] != seen[6:]              # shuffled, and reshuffled each epoch
    again = PairSchedule(pairs, "shuffled", pairs_per_step=4, epochs=2, seed=5)
    assert [again.step(k) for k in (2, 0, 1)] == [sh.step(k) for k in (2, 0, 1)]   # (seed, step) alone decide
    assert [p for k in range(3) for p in PairSchedule(pairs, "shuffled", 4, 2, seed=6).step(k)] != seen
    assert len(PairSchedule(pairs, "shuffled", 4, epochs=2, steps=7)) == 7
    with pytest.raises(IndexError):
        sh.step(3)


def test_learning_rate_warms_up_then_decays():
    cfg = AdaptConfig(lr=1e-3, warmup_steps=4, lr_final_fraction=0.1)
    lrs = [learning_rate(cfg, k, 24) for k in range(24)]
    assert lrs[:4] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])
    assert lrs[4] == pytest.approx(1e-3) and lrs[14] == pytest.approx(0.55e-3)
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:])) and lrs[-1] > 1e-4
    assert learning_rate(AdaptConfig.paper(), 100, 200) == pytest.approx(1e-5)   # the paper: constant


def test_adaptation_steps_train_and_log(scene, pretrained, tmp_path):
    seg = _segmenter(pretrained)
    before = copy.deepcopy(seg.network.state_dict())
    cfg = AdaptConfig(**FAST, steps=3)
    res = adapt([scene], seg, cfg, out_dir=tmp_path)
    recs = read_log(tmp_path / "log.jsonl")
    assert len(recs) == 3 == res.steps and res.pairs == 6
    assert all(len(r["pairs"]) == 2 for r in recs)
    trained = [p for r in recs for p in r["pairs"] if "skipped" not in p]
    assert trained and res.trained == len(trained) and all(p["matched"] >= 1 for p in trained)
    assert set(recs[0]["losses"]) == {"intra", "intra_bg", "inter", "mvss", "dense"}
    assert recs[0]["lr"] < recs[1]["lr"]                                       # warm-up
    assert any(not torch.equal(v, before[k]) for k, v in seg.network.state_dict().items())
    assert (tmp_path / "checkpoint.pt").is_file() and (tmp_path / "summary.json").is_file()
    assert set(res.seconds) >= {"prepare", "pose", "forward", "pseudo_labels", "association", "losses", "step"}
    # the frozen teacher's pseudo-labels are computed once and saved with the run
    assert (tmp_path / "pseudo_labels_round0.npz").is_file()
    # ablation: without the dense loss its term disappears from the log
    adapt([scene], _segmenter(pretrained), cfg.replace(w_dense=0.0), out_dir=tmp_path / "nodense")
    assert all("dense" not in r["losses"] for r in read_log(tmp_path / "nodense" / "log.jsonl"))
    # the paper's method: one pair per step in video order, its losses only
    res = adapt([scene], _segmenter(pretrained), AdaptConfig.paper(pose="gt", gap=3, max_pairs_per_sequence=2),
                out_dir=tmp_path / "paper")
    recs = read_log(tmp_path / "paper" / "log.jsonl")
    assert [(r["pairs"][0]["r"], r["pairs"][0]["t"]) for r in recs] == [(0, 3), (3, 6)]
    assert all(set(r["losses"]) <= {"intra", "mvss", "dense"} for r in recs)


def test_replay_adds_the_pretraining_loss_on_pretrain_domain_images(scene, pretrained, tmp_path):
    from adapt.mvss.replay import Replay

    cfg = AdaptConfig(**{**FAST, "replay_images": 2, "replay_scenes": 1}, steps=2)
    res = adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path)
    recs = read_log(tmp_path / "log.jsonl")
    assert res.trained >= 1 and all(r["losses"]["replay"] > 0 for r in recs if r["losses"])
    pool = Replay(1, 4, SIZE, seed=0)
    assert len(pool.samples) == 4 and pool.samples.labels.max() >= 1   # labelled pretrain-domain frames
    seg = _segmenter(pretrained)
    a, b = pool.loss(seg.network, 3, 2), pool.loss(seg.network, 3, 2)
    assert torch.equal(a, b) and a.requires_grad                        # deterministic for (seed, step)


def test_repeated_step_on_the_same_pairs_lowers_their_loss(scene, pretrained):
    cfg = AdaptConfig(**{**FAST, "lr": 1e-3, "warmup_steps": 0, "lr_final_fraction": 1.0})
    seg = _segmenter(pretrained)
    tr = MVSSTrainer(seg, cfg)
    plan = PairSchedule([FramePair(0, 5, 8), FramePair(0, 2, 5)], "paper", 2)
    tr.prepare([scene], plan, None)
    tr.refresh_labels([scene], 0)
    totals = []
    for _ in range(4):
        tr.step_index = 0  # same seeds every time
        totals.append(tr.train_step(plan.step(0), [scene], 1)["total"])
    assert totals[0] is not None and totals[-1] < totals[0]


@pytest.mark.parametrize("teacher", ["frozen", "ema"])
def test_resume_gives_the_uninterrupted_result(scene, pretrained, tmp_path, teacher):
    cfg = AdaptConfig(**FAST, steps=4, checkpoint_every=2, seed=3, teacher=teacher, ema_momentum=0.5)
    full = _segmenter(pretrained)
    adapt([scene], full, cfg, out_dir=tmp_path / "full")
    adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path / "part", stop_after=2)  # "interrupted"
    first = json.loads((tmp_path / "part" / "summary.json").read_text())
    again = _segmenter(pretrained)  # a fresh process starts from the pretrained weights
    res = adapt([scene], again, cfg, out_dir=tmp_path / "part")
    assert res.steps == 4 and res.wall_seconds > first["wall_seconds"] > 0
    assert _weights_equal(full, again)
    strip = lambda recs: [{k: v for k, v in r.items() if k != "seconds"} for r in recs]  # noqa: E731
    assert strip(read_log(tmp_path / "full" / "log.jsonl")) == strip(read_log(tmp_path / "part" / "log.jsonl"))


def test_a_refused_resume_touches_nothing(scene, pretrained, tmp_path):
    cfg = AdaptConfig(**FAST, steps=2)
    adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path, stop_after=1)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(ConfigError, match="other options"):
        adapt([scene], _segmenter(pretrained), cfg.replace(lr=1e-2), out_dir=tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_nothing_trained_is_an_error(scene, pretrained, tmp_path):
    blind = copy.deepcopy(scene)
    for f in blind.frames:
        f.depth_m[:] = 0.0
    with pytest.raises(NothingTrainedError, match="no pair was trained"):
        adapt([blind], _segmenter(pretrained), AdaptConfig(**FAST, steps=2), out_dir=tmp_path / "blind")
    nopose = copy.deepcopy(scene)
    for f in nopose.frames:
        f.T_world_cam = np.full((4, 4), np.nan)
    with pytest.raises(NothingTrainedError, match="reliable pose"):
        adapt([nopose], _segmenter(pretrained), AdaptConfig(**FAST, steps=2), out_dir=tmp_path / "nopose")


def test_sfm_pose_is_trained_jointly(scene, pretrained, tmp_path):
    cfg = AdaptConfig(**{**FAST, "pose": "sfm"}, pose_options={"size": [64, 48]}, steps=2)
    res = adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path)
    assert all("pose" in r["losses"] for r in read_log(tmp_path / "log.jsonl"))
    assert res.poses.pair_gap == cfg.gap  # the self-training (none here) would cover the pairs' gap
    fresh = type(res.poses)(options={"size": [64, 48]})  # same seed: the untrained network
    assert any(not torch.equal(a, b) for a, b in zip(res.poses.net.state_dict().values(),
                                                     fresh.net.state_dict().values()))


def test_sfm_on_a_gpu_device_is_refused_before_any_work(scene, pretrained, tmp_path):
    cfg = AdaptConfig(**{**FAST, "pose": "sfm"}, pose_options={"size": [64, 48]}, steps=2)
    with pytest.raises(ConfigError, match="pose network on the CPU only; use --device cpu"):
        adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path / "run", device="cuda")
    assert not (tmp_path / "run").exists()


def test_sfm_provider_takes_size_loss_and_weights_from_an_exported_checkpoint(scene, tmp_path):
    """An `mvss export-pose` file (no mask decoder, its own size and loss) plugs into `--pose sfm`."""
    from adapt.mvss.sfm import SfMPairPoses
    from adapt.pose import PoseExpNet, PoseLossConfig, PoseTrainConfig
    from adapt.pose.checkpoint import export_pose_weights, save_checkpoint

    torch.manual_seed(3)
    net = PoseExpNet(n_refs=1, output_exp=True, rotation="euler", pivot="depth", symmetric=True)
    cfg = PoseTrainConfig(size=(64, 48), pivot="depth", symmetric=True, output_exp=False,
                      loss=PoseLossConfig(photometric="ssim", use_exp=False, auto_mask=True))
    save_checkpoint(tmp_path / "full.pt", net, config=cfg.to_dict())
    export_pose_weights(tmp_path / "full.pt", tmp_path / "small.pt")
    prov = SfMPairPoses(options={"weights": str(tmp_path / "small.pt"), "self_train_steps": 2})
    assert prov.source.size == (64, 48)
    loss_cfg = prov.source.loss_config
    assert (loss_cfg.photometric, loss_cfg.use_exp, loss_cfg.auto_mask) == ("ssim", False, True)
    loss = prov.pose_loss(scene.frames[0], scene.frames[2])
    assert torch.isfinite(loss) and loss.requires_grad
    start = {k: v.clone() for k, v in prov.net.state_dict().items()}
    params = prov.parameters()
    prov.prepare(0, scene)
    assert all(a is b for a, b in zip(params, prov.parameters()))  # trained in place: the optimiser's tensors
    diffs = [float((prov.net.state_dict()[k] - start[k]).abs().max()) for k in start if start[k].is_floating_point()]
    assert 0 < max(diffs) < 0.05


def test_pairs_over_unreliable_frames_are_skipped_and_counted(scene, pretrained, tmp_path):
    """A tracked trajectory with one unreliable frame: every pair spanning it is skipped and counted;
    the fb check re-registers the pair (here: a fake backend that answers with gt, so it passes)."""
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

    cfg = AdaptConfig(**{**FAST, "pose": "fake-gt-test"}, schedule="paper")
    res = adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path / "a")
    pairs = [p for r in read_log(tmp_path / "a" / "log.jsonl") for p in r["pairs"]]
    spanning = [p for p in pairs if p["r"] <= 4 <= p["t"]]
    assert res.skipped_pose == len(spanning) == 4 and len(pairs) == 7
    assert all("lost" in p["skipped"] for p in spanning)
    FakeGT.calls = 0
    res = adapt([scene], _segmenter(pretrained), cfg.replace(pose_check="fb", max_pairs_per_sequence=2),
                out_dir=tmp_path / "b")
    assert FakeGT.calls == 4 and res.skipped_pose == 0  # forward + backward for each of the 2 pairs


def test_geometric_and_oracle_pseudo_labels(scene, pretrained, tmp_path):
    from adapt.mvss.pseudo import geometric_pseudo_labels

    batch = frames_to_batch([scene.frames[0]], SIZE)
    lab = geometric_pseudo_labels(batch["xyz"][0, 2].numpy(), batch["K"][0])
    assert lab.shape == (SIZE[1], SIZE[0]) and lab.max() >= 1      # the rendered objects stand on the table
    no_depth = lab[batch["valid"][0].numpy() == 0]
    assert (no_depth != 0).all() and (no_depth == -1).mean() > 0.5  # no depth: ignored, unless inside an object
    cfg = AdaptConfig(**{**FAST, "pseudo_labels": "geometric"}, steps=2)
    assert adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path / "geo").trained >= 1
    assert adapt([scene], _segmenter(pretrained), cfg.replace(pseudo_labels="oracle"),
                 out_dir=tmp_path / "oracle").trained >= 1
    with pytest.raises(ConfigError, match="pseudo_labels"):
        AdaptConfig(pseudo_labels="teacher")


def test_teachers(scene, pretrained):
    """ema: after one step teacher = m * before + (1 - m) * network; frozen: the pretrained network stays."""
    plan = PairSchedule([FramePair(0, 5, 8), FramePair(0, 1, 4)], "paper", 2)
    for teacher in ("ema", "frozen"):
        cfg = AdaptConfig(**{**FAST, "lr": 1e-3, "warmup_steps": 0}, teacher=teacher, ema_momentum=0.75)
        tr = MVSSTrainer(_segmenter(pretrained), cfg)
        tr.prepare([scene], plan, None)
        tr.refresh_labels([scene], 0)
        tr.train_step(plan.step(0), [scene], 1)
        net, tea = tr.network.state_dict(), tr.teacher.state_dict()
        assert any(not torch.equal(net[k], v) for k, v in pretrained.items())
        for k, before in pretrained.items():
            if teacher == "frozen":
                assert torch.equal(tea[k], before)
            elif before.dtype.is_floating_point:
                assert torch.allclose(tea[k], 0.75 * before + 0.25 * net[k], atol=1e-6)
    student = MVSSTrainer(_segmenter(pretrained), AdaptConfig(**FAST, teacher="student"))
    assert student.teacher is None
    with pytest.raises(ConfigError, match="ema_momentum"):
        AdaptConfig(ema_momentum=1.0)


def test_background_weight_follows_the_table_share(scene, pretrained, tmp_path):
    cfg = AdaptConfig(**{**FAST, "pairs_per_step": 1}, steps=2, background_intra_full_share=2.0)  # weight x share/2
    adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path)
    recs = [r for r in read_log(tmp_path / "log.jsonl") if r["losses"]]
    assert recs
    for r in recs:
        share = r["pairs"][0]["plane_share"]
        assert 0 < share <= 1
        l = r["losses"]
        expected = (cfg.w_intra * l["intra"] + cfg.w_intra_background * share / 2.0 * l["intra_bg"]
                    + cfg.w_inter * l["inter"] + cfg.w_mvss * l["mvss"] + cfg.w_dense * l["dense"])
        assert abs(r["total"] - expected) < 1e-3 * max(1.0, abs(expected))


def test_falling_object_count_is_reported_once(pretrained, caplog):
    """The self-training collapse (fewer and fewer pseudo-label objects) is logged, and kept in the summary."""
    import logging

    from adapt.mvss.trainer import OBJECTS_WINDOW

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


def test_fused_pseudo_labels_are_consistent_across_views_and_saved(scene, pretrained, tmp_path):
    """Fused over the video in 3D: one id per object in every view (gt poses), written once per round."""
    from adapt.mvss import pseudo_labels as pl

    cfg = AdaptConfig(**{**FAST, "pseudo_labels": "fused"}, fused_segments="geometric", steps=2,
                      fusion_options={"min_views": 2})
    res = adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path)
    assert res.trained >= 1
    labels = pl.load_labels(tmp_path / "pseudo_labels_round0.npz")
    assert len(labels) == len(scene)
    # the same fused object keeps its id: its pixels in two views overlap the same ground-truth object most
    for obj in range(1, max(int(l.max()) for l in labels.values()) + 1):
        owners = set()
        for i in (0, 9):
            from adapt.preprocess import resize_nearest

            gt = resize_nearest(scene[i].labels, SIZE)
            hit = gt[labels[(0, i)] == obj]
            if len(hit) > 20:
                owners.add(int(np.bincount(hit).argmax()))
        assert len(owners) <= 1
    # two rounds: the map is rebuilt from the adapted network half-way (a second file)
    two = cfg.replace(fusion_rounds=2, fused_segments="both", steps=2)
    adapt([scene], _segmenter(pretrained), two, out_dir=tmp_path / "two")
    assert (tmp_path / "two" / "pseudo_labels_round1.npz").is_file()
    with pytest.raises(ConfigError, match="fused_segments"):
        AdaptConfig(fused_segments="all")


def test_clustering_tuned_on_the_pseudo_labels(scene, pretrained, tmp_path):
    from adapt.checkpoint import load_segmenter
    from adapt.train_seg import TUNE_GRID

    seg = _segmenter(pretrained)
    before = seg.clustering.to_dict()
    cfg = AdaptConfig(**{**FAST, "pseudo_labels": "oracle"}, steps=2)
    res = adapt([scene], seg, cfg, out_dir=tmp_path / "tuned")
    assert res.clustering == seg.clustering.to_dict() and 0 < res.clustering_agreement <= 1
    assert {k: res.clustering[k] for k in TUNE_GRID[0]} in TUNE_GRID
    assert {k: v for k, v in res.clustering.items() if k not in TUNE_GRID[0]} == \
        {k: v for k, v in before.items() if k not in TUNE_GRID[0]}
    assert json.loads((tmp_path / "tuned" / "summary.json").read_text())["clustering"] == res.clustering
    assert load_segmenter(tmp_path / "tuned" / "checkpoint.pt").clustering.to_dict() == res.clustering
    again = _segmenter(pretrained)                      # rerun on the finished folder: resumes, tunes the same
    assert adapt([scene], again, cfg, out_dir=tmp_path / "tuned").clustering == res.clustering
    assert again.clustering.to_dict() == res.clustering
    seg = _segmenter(pretrained)
    res = adapt([scene], seg, cfg.replace(tune_clustering=False), out_dir=tmp_path / "kept")
    assert res.clustering is None and seg.clustering.to_dict() == before


def test_fit_passes_run_until_the_clusters_agree_with_the_pseudo_labels(scene, pretrained, tmp_path):
    from adapt.checkpoint import read_checkpoint

    cfg = AdaptConfig(**{**FAST, "pseudo_labels": "oracle"}, steps=2, fit_passes=3, fit_agreement=1.0)  # never agrees
    seg = _segmenter(pretrained)
    res = adapt([scene], seg, cfg, out_dir=tmp_path / "fit")
    assert res.fit_passes == 3 and all((tmp_path / "fit" / f"pass{k}" / "checkpoint.pt").is_file() for k in (2, 3))
    final = read_checkpoint(tmp_path / "fit" / "checkpoint.pt")
    assert final["meta"]["fit_passes"] == 3 and len(final["meta"]["fit_agreements"]) == 3
    assert all(torch.equal(v, seg.network.state_dict()[k]) for k, v in final["state_dict"].items())
    summary = json.loads((tmp_path / "fit" / "summary.json").read_text())
    assert summary["fit_passes"] == 3 and len(summary["fit_wall_seconds"]) == 3   # the counters: the last pass's
    assert summary["steps_scheduled"] == 2 and summary["finished"]
    again = _segmenter(pretrained)                      # a rerun on the finished folder trains no further
    assert adapt([scene], again, cfg, out_dir=tmp_path / "fit").fit_passes == 3 and _weights_equal(seg, again)
    # pass 2 is one more run of the schedule from pass 1's weights
    first = _segmenter(pretrained)
    adapt([scene], first, cfg.replace(fit_passes=1), out_dir=tmp_path / "first")
    adapt([scene], first, cfg.replace(fit_passes=1), out_dir=tmp_path / "second")
    two = _segmenter(pretrained)
    adapt([scene], two, cfg.replace(fit_passes=2), out_dir=tmp_path / "two")
    assert _weights_equal(first, two)
    one = adapt([scene], _segmenter(pretrained), cfg.replace(fit_agreement=0.0), out_dir=tmp_path / "agrees")
    assert one.fit_passes == 1 and not (tmp_path / "agrees" / "pass2").exists()
    net = adapt([scene], _segmenter(pretrained), cfg.replace(pseudo_labels="network"), out_dir=tmp_path / "net")
    assert net.fit_passes == 1                          # labels of the network itself: no further pass


def test_no_fit_pass_restarts_a_jointly_trained_pose_network(scene, pretrained, tmp_path):
    cfg = AdaptConfig(**{**FAST, "pose": "sfm", "pseudo_labels": "oracle"}, pose_options={"size": [64, 48]},
                      steps=2, fit_agreement=1.0)
    assert adapt([scene], _segmenter(pretrained), cfg, out_dir=tmp_path).fit_passes == 1
