"""CLI smoke tests of `mvss adapt`, `mvss demo`, `mvss consistency`, `mvss compare` (tiny inputs, gt poses)."""
import json
import math
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

from adapt.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    """A tiny checkpoint (a few supervised steps on a 64x48 pretrain-domain scene), so the tests do not
    depend on the shipped weights."""
    from adapt.checkpoint import save_checkpoint
    from adapt.losses import ucn_losses
    from adapt.networks import build_network
    from adapt.preprocess import frames_to_batch
    from mvss_geo.synth import SynthConfig, render_scene

    frames = render_scene(SynthConfig.for_domain("target"), seed=5, frames=4, size=(64, 48))
    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 16))
    b = frames_to_batch(frames, (64, 48))
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    for _ in range(10):
        i, e = ucn_losses(net(b["rgb"], b["xyz"]), b["labels"], max_pixels=200, generator=torch.Generator().manual_seed(0))
        opt.zero_grad()
        (i + e).backward()
        opt.step()
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, net, (64, 48), {"num_seeds": 30, "max_shift_pixels": 1000})
    return str(path)


#: what `--help` must not import: the libraries that take seconds to load (torch, Open3D, OpenCV, ...)
HEAVY = ("torch", "open3d", "cv2", "matplotlib", "gtsam", "kiss_icp", "scipy")


def test_help_of_every_subcommand_imports_no_heavy_library():
    code = ("import sys; from adapt.cli import COMMANDS, main\n"
            "for c in COMMANDS:\n"
            "    try: main([c, '--help'])\n"
            "    except SystemExit: pass\n"
            f"heavy = [m for m in {HEAVY!r} if m in sys.modules]\n"
            "assert not heavy, f'imported by --help: {heavy}'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "--pose" in r.stdout and "--full" in r.stdout and "--tiny" in r.stdout


def test_pose_source_names_come_from_the_registry(capsys):
    from adapt.cli.adapt import POSES
    from adapt.mvss.compare import ALL_POSES
    from mvss_geo.command_line import pose_source_names
    from odometry.registry import available

    assert pose_source_names() == ["gt", *available()]
    # POSES is read when the command module is imported (other tests may register more backends later)
    assert {"gt", "posegraph", "fusion", "sfm"} <= set(POSES) <= set(pose_source_names())
    assert set(ALL_POSES) <= set(POSES)
    with pytest.raises(SystemExit):
        main(["adapt", "--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse wraps lines, also at hyphens
    assert "|".join(POSES) in text


def test_adapt_command_on_a_graspnet_layout_scene(tmp_path, tiny_ckpt, capsys):
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    write_dataset(tmp_path / "data", SynthConfig.for_domain("target"), scenes=1, frames=8, split="adapt", size=(64, 48))
    scene = tmp_path / "data" / "scenes" / "scene_0000"
    out = tmp_path / "run"
    rc = main(["adapt", str(scene), "--pose", "gt", "--weights", tiny_ckpt, "--out", str(out), "--gap", "3",
               "--max-pairs", "2", "--no-progress"])
    assert rc == 0
    assert "steps 2" in capsys.readouterr().out
    assert len((out / "log.jsonl").read_text().splitlines()) == 2
    assert json.loads((out / "summary.json").read_text())["finished"]
    # the adapted checkpoint is an ordinary segmentation checkpoint
    from adapt.checkpoint import load_segmenter

    assert load_segmenter(out / "checkpoint.pt").size == (64, 48)
    # unknown pose source -> a clear error and exit code 1
    rc = main(["adapt", str(scene), "--pose", "nosuch", "--weights", tiny_ckpt, "--out", str(tmp_path / "x"),
               "--gap", "3", "--no-progress"])
    assert rc == 1 and "nosuch" in capsys.readouterr().err


def test_demo_tiny(tmp_path, tiny_ckpt, capsys):
    rc = main(["demo", "--tiny", "--pose", "gt", "--weights", tiny_ckpt, "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Overlap F" in out and "adapted" in out
    res = json.loads((tmp_path / "demo.json").read_text())
    keys = ("overlap_f", "boundary_f")
    before, after = ([res[w][k] for k in keys] for w in ("before", "after"))
    assert all(math.isfinite(v) and 0.0 <= v <= 100.0 for v in before + after), res
    assert before != after, "adapting changed no score: the network was not trained"
    row = next(line for line in out.splitlines() if line.startswith("adapted"))
    assert f"{after[0]:.1f}" in row and f"{after[1]:.1f}" in row  # the printed numbers are the saved ones
    assert list((tmp_path / "overlays").glob("*.png"))


def test_consistency_command_on_real_frames(tmp_path, tiny_ckpt, capsys, shared_data):
    rc = main(["consistency", str(shared_data / "tote-sample"), "--frames", "0:12", "--weights", tiny_ckpt,
               "--gap", "2", "--score-stride", "4", "--out", str(tmp_path / "c.json")])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "c.json").read_text())["results"][0]
    assert res["pairs"] >= 2
    if math.isnan(res["score"]):  # undefined only when no object was matched on any pair, and it says so
        assert res["mean_matched_objects"] == 0 and "undefined" in capsys.readouterr().out
    else:
        assert 0.0 <= res["score"] <= 1.0


def test_consistency_adapt_out_writes_before_after_overlays_without_a_ground_truth_tile(tmp_path, tiny_ckpt, capsys,
                                                                                          shared_data):
    import cv2

    rc = main(["consistency", str(shared_data / "tote-sample"), "--frames", "0:12", "--weights", tiny_ckpt,
               "--gap", "2", "--score-stride", "4", "--adapt-out", str(tmp_path / "ad"), "--steps", "1",
               "--max-pairs", "2", "--pose", "gt", "--adapt-option", "replay_images=0",
               "--adapt-option", "tune_clustering=false"])
    assert rc == 0, capsys.readouterr().err
    pngs = sorted((tmp_path / "ad" / "overlays").glob("*.png"))
    assert len(pngs) == 3 and "overlays:" in capsys.readouterr().out
    img = cv2.imread(str(pngs[0]))
    assert img.shape[1] == 3 * 640  # RGB | before | after: the tote has no labels to show


def test_consistency_score_is_a_share_where_objects_are_seen(tmp_path, tiny_ckpt, capsys):
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    write_dataset(tmp_path / "data", SynthConfig.for_domain("target"), scenes=1, frames=8, split="adapt", size=(64, 48))
    rc = main(["consistency", str(tmp_path / "data" / "scenes" / "scene_0000"), "--weights", tiny_ckpt,
               "--gap", "2", "--score-stride", "2", "--out", str(tmp_path / "c.json")])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "c.json").read_text())["results"][0]
    assert res["pairs"] >= 2 and res["mean_matched_objects"] > 0
    assert math.isfinite(res["score"]) and 0.0 < res["score"] <= 1.0, res


def test_compare_tiny(tmp_path, tiny_ckpt):
    rc = main(["compare", "--out", str(tmp_path), "--adapt-scenes", "1", "--heldout-scenes", "1", "--frames", "8",
               "--render-size", "64", "48", "--poses", "gt", "--default-pose", "gt", "--gap", "3", "--gaps", "3,2",
               "--no-ablation", "--ate-poses", "", "--eval-every", "4", "--max-pairs", "2", "--weights", tiny_ckpt,
               "--supervised-weights", tiny_ckpt, "--no-progress"])
    assert rc == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    assert [r["name"] for r in rep["rows"]] == ["pretrained", "supervised", "mvss-gt", "mvss-gt-paper", "mvss-gt-gap2"]
    paper = next(r for r in rep["rows"] if r["name"] == "mvss-gt-paper")["adapt_config"]
    assert paper["w_intra_background"] == 0 and not paper["dense_background_anchors"]
    assert (tmp_path / "report.md").read_text().startswith("# MVSS comparison on the synthetic target benchmark")
    assert (tmp_path / "f_per_row.png").is_file() and (tmp_path / "gap_sweep.png").is_file()
    assert "Table II" in (tmp_path / "report.md").read_text()
    from adapt.mvss.report import write_report

    write_report({**rep, "config": {**rep["config"], "domain": "clutter"}}, tmp_path / "clutter")
    md = (tmp_path / "clutter" / "report.md").read_text()
    assert md.startswith("# MVSS comparison on the synthetic clutter benchmark") and "held-out clutter scenes" in md


def test_adapt_pose_option_reaches_the_pose_provider(tmp_path, tiny_ckpt, capsys):
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    write_dataset(tmp_path / "data", SynthConfig.for_domain("target"), scenes=1, frames=6, split="adapt", size=(64, 48))
    scene = str(tmp_path / "data" / "scenes" / "scene_0000")
    base = ["adapt", scene, "--weights", tiny_ckpt, "--gap", "2", "--max-pairs", "1", "--no-progress"]
    # an unknown key -> exit 1, the error names the key (gt takes none; a backend rejects what it lacks)
    assert main(base + ["--pose", "gt", "-o", "foo=1", "--out", str(tmp_path / "a")]) == 1
    assert "foo" in capsys.readouterr().err
    assert main(base + ["--pose", "rgbd", "--pose-option", "nosuchkey=2", "--out", str(tmp_path / "b")]) == 1
    assert "nosuchkey" in capsys.readouterr().err
    # a known key is parsed (int) and passed to the backend, and saved with the run's config (rgbd does not
    # track this 64x48 render reliably, so the one pair is skipped: zero trained pairs is an error saying so)
    out = tmp_path / "c"
    assert main(base + ["--pose", "rgbd", "-o", "downsample=2", "--out", str(out)]) == 1
    assert "none of the 1 pairs has a reliable pose" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["pose_options"] == {"downsample": 2}


def test_adapt_flags_map_to_the_adapt_config():
    import argparse

    from adapt.mvss.config import PAPER_OVERRIDES, AdaptConfig
    from adapt.cli.adapt import add_adapt_options, config_from_args
    from adapt.cli.compare import add_arguments, build_config
    from mvss_geo.errors import ConfigError

    p = argparse.ArgumentParser()
    add_adapt_options(p)
    assert config_from_args(p.parse_args([])) == AdaptConfig()
    paper = config_from_args(p.parse_args(["--paper"]))
    assert paper == AdaptConfig.paper() and all(getattr(paper, k) == v for k, v in PAPER_OVERRIDES.items())
    cfg = config_from_args(p.parse_args(["--schedule", "paper", "--pairs-per-step", "2", "--steps", "7",
                                         "--teacher", "ema", "--pseudo-labels", "geometric", "--no-dense",
                                         "--max-pairs", "3", "--adapt-option", "ema_momentum=0.9"]))
    assert (cfg.schedule, cfg.pairs_per_step, cfg.steps, cfg.teacher, cfg.pseudo_labels, cfg.w_dense,
            cfg.max_pairs_per_sequence, cfg.ema_momentum) == ("paper", 2, 7, "ema", "geometric", 0.0, 3, 0.9)
    with pytest.raises(ConfigError, match="no_such_option"):
        config_from_args(p.parse_args(["--adapt-option", "no_such_option=1"]))
    with pytest.raises(SystemExit):                 # argparse: --max-pairs must be >= 1
        p.parse_args(["--max-pairs", "0"])
    with pytest.raises(ConfigError, match="max_pairs_per_sequence"):
        AdaptConfig(max_pairs_per_sequence=0)
    c = argparse.ArgumentParser()
    add_arguments(c)
    assert build_config(c.parse_args(["--out", "x", "--adapt-option", "epochs=2"])).adapt["epochs"] == 2
    with pytest.raises(ConfigError, match="no_such_option"):
        build_config(c.parse_args(["--out", "x", "--adapt-option", "no_such_option=1"]))


def test_compare_row_switches():
    import argparse

    from adapt.mvss.compare import row_plan
    from adapt.cli.compare import add_arguments, build_config

    c = argparse.ArgumentParser()
    add_arguments(c)
    names = [n for n, _ in row_plan(build_config(c.parse_args(["--out", "x"])))]
    assert "mvss-posegraph-paper" in names and "mvss-posegraph-nodense" in names
    names = [n for n, _ in row_plan(build_config(c.parse_args(["--out", "x", "--no-paper-row", "--no-ablation"])))]
    assert not any(n.endswith(("-paper", "-nodense")) for n in names)
    plan = dict(row_plan(build_config(c.parse_args(["--out", "x", "--repeats", "3", "--adapt-option", "seed=4"]))))
    assert plan["mvss-posegraph-seed5"]["seed"] == 5 and plan["mvss-posegraph-seed6"]["seed"] == 6
    assert "mvss-posegraph-seed4" not in plan and "seed" not in plan["mvss-posegraph"]   # seed 4 from --adapt-option


def test_compare_targets_of_repeats_are_their_mean_with_the_range():
    from adapt.mvss.compare import CompareConfig, targets

    def row(name, of, bf):
        s = {"overlap_f": of, "boundary_f": bf}
        return {"name": name, "heldout_scenes": s, "adapted_scenes": s, "run": {"pairs_per_second": 1.0,
                                                                                 "peak_rss_mb": 1.0, "seconds_by_stage": {}}}

    rows = [row("pretrained", 60, 20), row("supervised", 80, 60), row("mvss-posegraph", 70, 40),
            row("mvss-posegraph-seed1", 64, 30), row("mvss-posegraph-gap3", 10, 10)]
    t = targets(rows, CompareConfig(repeats=2))["heldout_scenes"]
    assert t["repeats"] == 2 and t["overlap_f_mean"] == 67 and t["boundary_f_mean"] == 35
    assert t["overlap_f_gap_recovered"] == pytest.approx(0.35)
    assert t["overlap_f_gap_recovered_range"] == pytest.approx([0.2, 0.5])
    assert t["boundary_f_gap_recovered"] == pytest.approx(0.375) and t["overlap_f_change"] == 7
    one = targets(rows[:3], CompareConfig())["heldout_scenes"]
    assert one["overlap_f_gap_recovered"] == pytest.approx(0.5) and "overlap_f_gap_recovered_range" not in one


def test_compare_learning_curve_matches_the_uninterrupted_pass(tmp_path, tiny_ckpt):
    base = ["compare", "--adapt-scenes", "2", "--heldout-scenes", "1", "--frames", "8", "--render-size", "64", "48",
            "--poses", "gt", "--default-pose", "gt", "--gap", "3", "--gaps", "3", "--no-ablation", "--no-paper-row",
            "--ate-poses", "", "--eval-every", "4", "--max-pairs", "2", "--weights", tiny_ckpt,
            "--supervised-weights", tiny_ckpt, "--no-progress"]
    assert main(base + ["--out", str(tmp_path / "curve"), "--curve", "1,5"]) == 0  # 5 > scenes: ignored
    assert main(base + ["--out", str(tmp_path / "plain")]) == 0
    rows = {d: {r["name"]: r for r in json.loads((tmp_path / d / "report.json").read_text())["rows"]}
            for d in ("curve", "plain")}
    curve = rows["curve"]["mvss-gt"]["curve"]
    assert [(p["scenes"], p["steps"]) for p in curve] == [(1, 2), (2, 4)]
    assert "curve" not in rows["plain"]["mvss-gt"]
    # stopping to score the held-out scene does not change the pass
    assert curve[-1]["heldout_scenes"] == rows["plain"]["mvss-gt"]["heldout_scenes"]
    assert rows["curve"]["mvss-gt"]["run"]["steps"] == 4
    assert (tmp_path / "curve" / "curve.png").is_file()
    assert "Learning curve" in (tmp_path / "curve" / "report.md").read_text()


def test_long_sequential_benchmarks_render_scenes_on_use():
    """Above `in_memory_scenes` adapt scenes only the scene in use is held; its frames are the same."""
    import numpy as np

    from adapt.mvss.compare import CompareConfig, RenderedScene, render_benchmark

    cfg = CompareConfig(adapt_scenes=2, heldout_scenes=1, frames=3, render_size=(64, 48), in_memory_scenes=1)
    adapt_seqs, held = render_benchmark(cfg)
    assert all(isinstance(s, RenderedScene) for s in adapt_seqs) and not isinstance(held[0], RenderedScene)
    eager, _ = render_benchmark(CompareConfig(adapt_scenes=2, heldout_scenes=1, frames=3, render_size=(64, 48)))
    for lazy_seq, seq in zip(adapt_seqs, eager):
        assert len(lazy_seq) == len(seq) == 3 and lazy_seq.name == seq.name
        assert np.array_equal(lazy_seq.gt_poses, seq.gt_poses)
        for i in range(3):
            assert np.array_equal(lazy_seq[i].rgb, seq[i].rgb) and np.array_equal(lazy_seq[i].labels, seq[i].labels)
    assert len(RenderedScene._last) == 1


def test_a_finished_row_made_from_other_weights_at_the_same_path_is_not_reused(tmp_path):
    from adapt.mvss.compare import CompareConfig, _finished_row, _row_key

    pre, sup = tmp_path / "pre.pt", tmp_path / "sup.pt"
    pre.write_bytes(b"pretrained v1")
    sup.write_bytes(b"supervised v1")
    cfg = CompareConfig(weights=str(pre), supervised_weights=str(sup))
    for name in ("pretrained", "supervised"):
        (tmp_path / f"{name}.json").write_text(json.dumps({"name": name, "row_key": _row_key(cfg, name)}))
    assert _finished_row(tmp_path / "supervised.json", cfg, "supervised") is not None
    sup.write_bytes(b"supervised v2")          # retrained, same path
    assert _finished_row(tmp_path / "supervised.json", cfg, "supervised") is None
    assert _finished_row(tmp_path / "pretrained.json", cfg, "pretrained") is not None
    pre.write_bytes(b"pretrained v2")
    assert _finished_row(tmp_path / "pretrained.json", cfg, "pretrained") is None


def test_a_finished_row_of_other_adaptation_options_is_not_reused(tmp_path):
    from adapt.mvss.compare import CompareConfig, _finished_row, _row_key, row_config

    cfg = CompareConfig()
    overrides = {"pose": "posegraph", "pose_options": {}}
    path = tmp_path / "mvss-posegraph.json"
    row = {"name": "mvss-posegraph", "row_key": _row_key(cfg, "mvss-posegraph"),
           "adapt_config": row_config(cfg, overrides).to_dict()}
    path.write_text(json.dumps(row))
    assert _finished_row(path, cfg, "mvss-posegraph", overrides) is not None
    # the same command after a default of the code changed (here: as if the saved row had another lr)
    path.write_text(json.dumps({**row, "adapt_config": {**row["adapt_config"], "lr": 1.0}}))
    assert _finished_row(path, cfg, "mvss-posegraph", overrides) is None
    assert _finished_row(path, cfg, "pretrained") is None      # another row's key
