"""Bad input to `odometry` and `mvss`: a clear one-line error or a flagged result, the right exit code,
and no earlier output altered (tiny sequences; the mvss adapt cases use a tiny checkpoint)."""
from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from adapt.cli import main as mvss
from mvss_geo.run_manifest import MANIFEST_NAME, read_manifest
from odometry.cli import main as odometry


def torch_cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


def snapshot(path):
    """{relative path: bytes} of a file or of every file under a folder."""
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ": error: " in ln]
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def seq(make_7scenes):
    return make_7scenes(numbers=(0, 1, 2, 3))


@pytest.fixture
def traj(seq, tmp_path):
    """An earlier `odometry run` output (trajectory, manifest, report) that bad reruns must not alter."""
    out = tmp_path / "out" / "traj.txt"
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(out), "--report",
                     str(tmp_path / "out" / "report.json"), "--no-progress"]) == 0
    return out


# ------------------------------------------------------------------ odometry run: paths and options
@pytest.mark.parametrize("flags, message", [
    (["--out", "{tmp}"], "--out {tmp}: is a folder; give a file name"),
    (["--out", "{tmp}/out/traj.txt/x.txt"], "traj.txt is a file, not a folder"),
    (["--out", "{tmp}/t2.txt", "--report", "{tmp}/out"], "--report {tmp}/out: is a folder; give a file name"),
    (["--out", "{tmp}/t2.txt", "-o", "bogus=1"], "takes no option bogus; its options: method, criteria_iterations"),
    (["--out", "{tmp}/out/traj.txt", "--backend", "icp"], "options.backend (run: \"rgbd\", now: \"icp\")"),
    (["--out", "{tmp}/out/traj.txt", "--start", "1"], "sequence content"),
    (["--out", "{tmp}/t2.txt", "--backend", "nope"], "unknown pose backend 'nope'"),
])
def test_odometry_run_refuses_before_work(seq, traj, tmp_path, capsys, flags, message):
    before = snapshot(tmp_path / "out")
    capsys.readouterr()
    argv = ["run", str(seq), "--no-progress"] + [f.format(tmp=tmp_path) for f in flags]
    if "--backend" not in flags:
        argv += ["--backend", "rgbd"]
    assert odometry(argv) == 1
    line = error_line(capsys)
    assert message.format(tmp=tmp_path) in line
    assert "frames, median" not in capsys.readouterr().out  # nothing was tracked
    assert snapshot(tmp_path / "out") == before
    assert not (tmp_path / "t2.txt").exists()


def test_odometry_run_unwritable_folder(seq, tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(ro) else real(p, mode))
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(ro / "t.txt"), "--no-progress"]) == 1
    assert f"folder {ro} is not writable" in error_line(capsys)


@pytest.mark.parametrize("flag", ["--stride", "--end"])
def test_odometry_numeric_options_checked(seq, tmp_path, flag, capsys):
    with pytest.raises(SystemExit) as e:
        odometry(["run", str(seq), flag, "0", "--out", str(tmp_path / "t.txt")])
    assert e.value.code == 2 and "must be >= 1" in capsys.readouterr().err


def test_odometry_rerun_same_inputs_goes_on_and_overwrite_replaces(seq, traj, tmp_path):
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(traj), "--no-progress"]) == 0
    assert read_manifest(str(traj) + ".run.json")["runs"] == 2
    assert odometry(["run", str(seq), "--backend", "icp", "--out", str(traj), "--overwrite", "--no-progress"]) == 0
    m = read_manifest(str(traj) + ".run.json")
    assert m["options"]["backend"] == "icp" and m["status"] == "finished" and "runs" not in m


def test_odometry_run_does_not_replace_a_file_it_did_not_write(seq, tmp_path, capsys):
    gt = tmp_path / "groundtruth.txt"
    gt.write_text("0 0 0 0 0 0 0 1\n")
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(gt), "--no-progress"]) == 1
    assert "not written by a run of this tool" in error_line(capsys)
    assert gt.read_text() == "0 0 0 0 0 0 0 1\n"


def test_odometry_compare_paths_and_options(seq, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert odometry(["compare", str(seq), "--backends", "rgbd", "--out", str(f), "--no-progress"]) == 1
    assert "--out" in error_line(capsys) and f.read_text() == "x"
    assert odometry(["compare", str(seq), "--backends", "rgbd,icp(bogus=2)", "--out", str(tmp_path / "c"),
                     "--no-progress"]) == 1
    assert "'icp' takes no option bogus" in error_line(capsys)
    assert not (tmp_path / "c").exists()


# ------------------------------------------------------------------ "what holds": data errors name the file
def _break(root, case):
    d = root / "frame-000002.depth.png"
    if case == "truncated":
        d.write_bytes(d.read_bytes()[:60])
    elif case == "not an image":
        d.write_text("hello")
    elif case == "8-bit depth":
        cv2.imwrite(str(d), np.full((24, 32), 9, np.uint8))
    elif case == "size mismatch":
        cv2.imwrite(str(d), np.full((12, 16), 900, np.uint16))
    elif case == "bad intrinsics":
        d = root / "camera-intrinsics.txt"
        d.write_text("0 0 16\n0 0 12\n0 0 1\n")
    return d.name


@pytest.mark.parametrize("case", ["truncated", "not an image", "8-bit depth", "size mismatch", "bad intrinsics"])
def test_bad_data_is_an_error_naming_the_file(seq, traj, tmp_path, capsys, case):
    before = snapshot(tmp_path / "out")
    name = _break(seq, case)
    capsys.readouterr()
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(tmp_path / "new.txt"), "--no-progress"]) == 1
    assert name in error_line(capsys)
    assert not (tmp_path / "new.txt").exists()
    m = read_manifest(tmp_path / "new.txt.run.json")  # none where the sequence cannot even be opened
    assert m is None and case == "bad intrinsics" or m["status"] == "failed" and name in m["error"]
    # into the earlier output: the inputs changed, so refused; replacing it fails on the data and keeps it
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(traj), "--no-progress"]) == 1
    line = error_line(capsys)
    assert "sequence content" in line or case == "bad intrinsics" and name in line
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(traj), "--overwrite", "--no-progress"]) == 1
    assert name in error_line(capsys)
    assert snapshot(tmp_path / "out") == before


def test_colour_only_folders_say_no_depth_images(seq, tmp_path, capsys):
    for layout in ("7scenes", "folder", "subfolder"):
        d = tmp_path / f"colour_{layout}"
        for n, src in enumerate(sorted(seq.glob("*.color.png"))):
            name = {"7scenes": src.name, "folder": f"{n:06d}-color.png", "subfolder": f"color/{n:06d}.png"}[layout]
            (d / name).parent.mkdir(parents=True, exist_ok=True)
            (d / name).write_bytes(src.read_bytes())
        assert odometry(["run", str(d), "--out", str(tmp_path / "t.txt"), "--no-progress"]) == 1
        line = error_line(capsys)
        assert f"{d}: no depth images" in line, line


def test_intrinsics_from_the_command_line(seq, tmp_path, capsys):
    (seq / "camera-intrinsics.txt").unlink()
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(tmp_path / "a.txt"), "--no-progress"]) == 1
    assert "--intrinsics fx,fy,cx,cy" in error_line(capsys)
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(tmp_path / "a.txt"), "--intrinsics",
                     "30,30,16,12", "--no-progress"]) == 0
    (tmp_path / "k.json").write_text(json.dumps({"fx": 30, "fy": 30, "cx": 16, "cy": 12}))
    assert odometry(["run", str(seq), "--backend", "rgbd", "--out", str(tmp_path / "b.txt"), "--intrinsics",
                     str(tmp_path / "k.json"), "--no-progress"]) == 0
    # the same K either way: the same inputs
    fp = [read_manifest(tmp_path / f"{n}.txt.run.json")["inputs"]["sequence"]["fingerprint"] for n in "ab"]
    assert fp[0] == fp[1]


# ------------------------------------------------------------------ odometry eval
def _tum(path, stamps, xs):
    path.write_text("".join(f"{t:.6f} {x:.6f} 0 0 0 0 0 1\n" for t, x in zip(stamps, xs)))
    return path


def test_odometry_eval_sorts_unsorted_and_refuses_repeated_timestamps(tmp_path, capsys):
    t = np.arange(20) / 30.0
    x = 0.01 * np.arange(20) ** 1.5
    gt = _tum(tmp_path / "gt.txt", t, x)
    est = _tum(tmp_path / "est.txt", t, x + 0.001 * np.sin(np.arange(20)))
    order = np.random.default_rng(0).permutation(20)
    shuffled = _tum(tmp_path / "shuffled.txt", t[order], (x + 0.001 * np.sin(np.arange(20)))[order])
    for name in ("est", "shuffled"):
        assert odometry(["eval", str(gt), str(tmp_path / f"{name}.txt"), "--json", str(tmp_path / f"{name}.json")]) == 0
    res = {n: json.loads((tmp_path / f"{n}.json").read_text()) for n in ("est", "shuffled")}
    assert res["shuffled"]["rpe"] == res["est"]["rpe"] and res["shuffled"]["ate_m"] == res["est"]["ate_m"]
    dup = _tum(tmp_path / "dup.txt", np.r_[t[:5], t[4], t[5:]], np.r_[x[:5], x[4], x[5:]])
    capsys.readouterr()
    assert odometry(["eval", str(gt), str(dup)]) == 1
    assert "appears on lines 5, 6" in error_line(capsys)
    # a reference with a repeated time (published ground truth has them) keeps its first line, with a warning
    dup_ref = _tum(tmp_path / "dup_ref.txt", np.r_[t[:5], t[4], t[5:]], np.r_[x[:5], x[4] + 1.0, x[5:]])
    assert odometry(["eval", str(dup_ref), str(est), "--json", str(tmp_path / "dup_ref.json")]) == 0
    assert json.loads((tmp_path / "dup_ref.json").read_text())["ate_m"] == res["est"]["ate_m"]
    capsys.readouterr()
    assert odometry(["eval", str(gt), str(est), "--json", str(tmp_path)]) == 1
    assert "--json" in error_line(capsys)
    with pytest.raises(SystemExit):
        odometry(["eval", str(gt), str(est), "--delta", "0"])


@pytest.mark.parametrize("content, message", [("1.0 2 3\n", "expected 8 columns"), ("1 a 0 0 0 0 0 1\n", "not a number")])
def test_odometry_eval_malformed_lines(tmp_path, capsys, content, message):
    gt = _tum(tmp_path / "gt.txt", np.arange(5) / 30.0, np.zeros(5))
    (tmp_path / "bad.txt").write_text(content)
    assert odometry(["eval", str(gt), str(tmp_path / "bad.txt")]) == 1
    line = error_line(capsys)
    assert "bad.txt:1" in line and message in line


def test_odometry_eval_non_overlapping_timestamps(tmp_path, capsys):
    gt = _tum(tmp_path / "gt.txt", np.arange(5) / 30.0, np.zeros(5))
    est = _tum(tmp_path / "est.txt", 100 + np.arange(5) / 30.0, np.zeros(5))
    assert odometry(["eval", str(gt), str(est)]) == 1
    line = error_line(capsys)
    assert "no matching timestamps" in line and "100.000..100.133" in line


# ------------------------------------------------------------------ mvss segment
def test_segment_run_folders_do_not_mix(seq, tmp_path, capsys):
    out = tmp_path / "seg"
    base = ["segment", str(seq), "--method", "geometric", "--out", str(out)]
    assert mvss(base) == 0
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "finished" and len(list((out / "labels").glob("*.png"))) == 4
    before = snapshot(out)
    capsys.readouterr()
    assert mvss(base + ["--every", "2"]) == 1  # other options: refused, nothing changed
    assert "options.every (run: 1, now: 2)" in error_line(capsys)
    assert snapshot(out) == before
    assert mvss(base + ["--every", "2", "--overwrite"]) == 0  # cleared first: no stale frame of the other run
    assert sorted(p.name for p in (out / "labels").glob("*.png")) == ["frame-000000.png", "frame-000002.png"]
    f = tmp_path / "a_file"
    f.write_text("x")
    assert mvss(["segment", str(seq), "--method", "geometric", "--out", str(f)]) == 1
    assert "is a file, not a folder" in error_line(capsys)
    with pytest.raises(SystemExit):
        mvss(base + ["--every", "0"])
    assert "--every: must be >= 1" in capsys.readouterr().err
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    assert mvss(["segment", str(seq), "--method", "geometric", "--out", str(user), "--overwrite"]) == 1
    assert "not a run folder" in error_line(capsys) and snapshot(user) == {"notes.txt": b"mine"}


def test_segment_read_error_marks_the_folder_failed(seq, tmp_path, capsys):
    (seq / "frame-000002.depth.png").write_bytes(b"\x89PNG broken")
    out = tmp_path / "seg"
    assert mvss(["segment", str(seq), "--method", "geometric", "--out", str(out)]) == 1
    assert "frame-000002.depth.png" in error_line(capsys)
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "failed" and "frame-000002.depth.png" in m["error"]


def test_segment_all_invalid_depth_warns(seq, tmp_path, capsys):
    for d in seq.glob("*.depth.png"):
        cv2.imwrite(str(d), np.zeros((24, 32), np.uint16))
    assert mvss(["segment", str(seq), "--method", "geometric", "--out", str(tmp_path / "seg")]) == 0
    err = capsys.readouterr().err
    assert "4 of 4 frames have no valid depth" in err and "the segmentation is empty" in err


# ------------------------------------------------------------------ mvss adapt / compare
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    torch = pytest.importorskip("torch")
    from adapt.checkpoint import save_checkpoint
    from adapt.networks import build_network

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, build_network("small", widths=(8, 16, 16, 16)), (64, 48),
                    {"num_seeds": 30, "max_shift_pixels": 1000})
    return str(path)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    root = tmp_path_factory.mktemp("syn")
    write_dataset(root, SynthConfig.for_domain("target"), scenes=2, frames=6, split="adapt", size=(64, 48))
    return sorted((root / "scenes").glob("scene_*"))


def _adapt(scene, out, *extra, weights):
    # the tiny network's own clusters (a frozen teacher) and no replay: the CLI's mechanics, in seconds
    return mvss(["adapt", str(scene), "--pose", "gt", "--weights", weights, "--out", str(out), "--gap", "2",
                 "--max-pairs", "2", "--pseudo-labels", "network", "--adapt-option", "replay_images=0",
                 "--no-progress", *extra])


def test_adapt_resume_with_other_inputs_is_refused_before_the_library(scenes, tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "A"
    assert _adapt(scenes[0], out, weights=tiny_ckpt) == 0
    assert read_manifest(out / MANIFEST_NAME)["status"] == "finished"
    before = snapshot(out)
    other_weights = tmp_path / "other.pt"
    other_weights.write_bytes(open(tiny_ckpt, "rb").read() + b"\0")
    for extra, scene, weights, message in [
            ((), scenes[1], tiny_ckpt, "sequences.0 content"),
            ((), scenes[0], str(other_weights), "weights content"),
            (("--frames", "0:5"), scenes[0], tiny_ckpt, "frames"),
            (("--lr", "0.5"), scenes[0], tiny_ckpt, "options.lr")]:
        capsys.readouterr()
        assert _adapt(scene, out, *extra, weights=weights) == 1
        assert message in error_line(capsys)
        assert snapshot(out) == before  # config.json included: the library was never reached
    # the same inputs resume (nothing left to do): the same weights
    from adapt.checkpoint import read_checkpoint

    weights_before = read_checkpoint(out / "checkpoint.pt")["state_dict"]
    assert _adapt(scenes[0], out, weights=tiny_ckpt) == 0
    weights_after = read_checkpoint(out / "checkpoint.pt")["state_dict"]
    assert all(weights_before[k].equal(weights_after[k]) for k in weights_before)
    # --overwrite starts over with the other options
    assert _adapt(scenes[0], out, "--lr", "0.5", "--overwrite", weights=tiny_ckpt) == 0
    assert read_manifest(out / MANIFEST_NAME)["options"]["lr"] == 0.5
    assert json.loads((out / "config.json").read_text())["lr"] == 0.5


def test_adapt_zero_trained_pairs_is_an_error(scenes, tiny_ckpt, tmp_path, capsys):
    import shutil

    scene = tmp_path / "dark" / "scene_0000"
    shutil.copytree(scenes[0], scene)
    for d in scene.rglob("depth/*.png"):
        cv2.imwrite(str(d), np.zeros((48, 64), np.uint16))
    out = tmp_path / "run"
    assert _adapt(scene, out, weights=tiny_ckpt) == 1
    line = error_line(capsys)
    assert "no pair was trained" in line and "had no matched object" in line and "0 failed the pose check" in line
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "failed" and "no pair was trained" in m["error"]
    with pytest.raises(SystemExit) as e:
        _adapt(scenes[0], tmp_path / "z", "--max-pairs", "0", weights=tiny_ckpt)
    assert e.value.code == 2 and "must be >= 1" in capsys.readouterr().err


def test_adapt_bad_frames_and_out_paths(scenes, tiny_ckpt, tmp_path, capsys):
    assert _adapt(scenes[0], tmp_path / "r", "--frames", "a:b", weights=tiny_ckpt) == 1
    assert "--frames 'a:b'" in error_line(capsys)
    f = tmp_path / "file"
    f.write_text("x")
    assert _adapt(scenes[0], f, weights=tiny_ckpt) == 1
    assert "is a file, not a folder" in error_line(capsys) and f.read_text() == "x"


def test_compare_folder_of_other_weights_is_refused(tiny_ckpt, tmp_path, capsys):
    import argparse

    from adapt.cli.compare import add_arguments, build_config, claim_run_dir
    from mvss_geo.run_manifest import RunFolderError

    p = argparse.ArgumentParser()
    add_arguments(p)
    out = tmp_path / "cmp"
    args = p.parse_args(["--out", str(out), "--weights", tiny_ckpt, "--supervised-weights", tiny_ckpt])
    claim_run_dir(args, build_config(args)).finish()
    (out / "report.json").write_text("{}")  # what the run wrote
    # another list of rows resumes (finished rows stay valid); other weights or benchmark sizes do not
    more_rows = p.parse_args(["--out", str(out), "--weights", tiny_ckpt, "--supervised-weights", tiny_ckpt,
                              "--gaps", "3", "--no-ablation"])
    assert claim_run_dir(more_rows, build_config(more_rows)).resumed
    other = tmp_path / "other.pt"
    other.write_bytes(open(tiny_ckpt, "rb").read() + b"\0")
    for flags, message in ((["--weights", str(other)], "weights content"), (["--frames", "32"], "options.frames")):
        a = p.parse_args(["--out", str(out), "--supervised-weights", tiny_ckpt, *flags]
                         + ([] if "--weights" in flags else ["--weights", tiny_ckpt]))
        with pytest.raises(RunFolderError, match=message):
            claim_run_dir(a, build_config(a))


def test_adapt_interrupted_then_rerun_resumes_to_the_same_weights(scenes, tiny_ckpt, tmp_path, monkeypatch):
    import adapt.mvss.trainer as trainer
    from adapt.checkpoint import read_checkpoint

    assert _adapt(scenes[0], tmp_path / "full", "--checkpoint-every", "1", weights=tiny_ckpt) == 0
    real = trainer.adapt

    def killed(*a, **kw):  # one step, then the process "dies"
        real(*a, **{**kw, "stop_after": 1})
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "adapt", killed)
    assert _adapt(scenes[0], tmp_path / "part", "--checkpoint-every", "1", weights=tiny_ckpt) == 130
    assert read_manifest(tmp_path / "part" / MANIFEST_NAME)["status"] == "failed"
    monkeypatch.setattr(trainer, "adapt", real)
    assert _adapt(scenes[0], tmp_path / "part", "--checkpoint-every", "1", weights=tiny_ckpt) == 0
    m = read_manifest(tmp_path / "part" / MANIFEST_NAME)
    assert m["status"] == "finished" and m["runs"] == 2
    a, b = (read_checkpoint(tmp_path / d / "checkpoint.pt")["state_dict"] for d in ("full", "part"))
    assert all(a[k].equal(b[k]) for k in a)
    strip = lambda d: [{k: v for k, v in json.loads(ln).items() if k != "seconds"}  # noqa: E731
                       for ln in (tmp_path / d / "log.jsonl").read_text().splitlines()]
    assert strip("full") == strip("part")


def test_odometry_eval_on_a_published_reference_with_a_repeated_time_reads_as_evo(shared_data, capsys):
    """TUM fr2/desk's ground truth repeats one timestamp (lines 10862, 10863); evo reads the pair of files."""
    sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.tools import file_interface

    d = shared_data / "tum-trajectories"
    gt, est = d / "fr2_desk_groundtruth.txt", d / "fr2_desk_ORB.txt"
    if not gt.is_file() or not est.is_file():
        pytest.skip("fr2_desk trajectories not in the shared data")
    from odometry.cli.eval import evaluate

    res = evaluate(str(gt), str(est))
    ref, e = sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(gt)),
                                         file_interface.read_tum_trajectory_file(str(est)), max_diff=0.01)
    e.align(ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    assert res["matched_poses"] == ref.num_poses
    assert res["ate_m"]["rmse"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)


@pytest.mark.skipif(torch_cuda_available(), reason="this machine has a CUDA device")
def test_device_without_cuda_is_refused_before_any_work(seq, tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "seg"
    assert mvss(["segment", str(seq), "--weights", str(tiny_ckpt), "--out", str(out), "--device", "cuda"]) == 1
    assert "--device cuda: no CUDA device available" in error_line(capsys) and not out.exists()
    assert mvss(["segment", str(seq), "--weights", str(tiny_ckpt), "--out", str(out), "--device", "tpu"]) == 1
    assert "--device 'tpu': not a device: use cpu, cuda" in error_line(capsys) and not out.exists()
    assert mvss(["segment", str(seq), "--weights", str(tiny_ckpt), "--out", str(out), "--device", "meta"]) == 1
    assert "--device meta: not supported" in error_line(capsys) and not out.exists()
    assert mvss(["compare", "--out", str(tmp_path / "cmp"), "--device", "cuda:1"]) == 1
    assert "no CUDA device available" in error_line(capsys) and not (tmp_path / "cmp").exists()
    assert mvss(["segment", str(seq), "--weights", str(tiny_ckpt), "--out", str(out), "--device", "cpu"]) == 0
    assert len(list((out / "labels").glob("*.png"))) == 4
