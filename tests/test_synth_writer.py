"""GraspNet-layout writer: read back through the GraspNet reader, resume/idempotence, CLI."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from adapt.cli import main
from mvss_geo.datasets import open_sequence
from mvss_geo.datasets.graspnet import GraspNetSequence
from mvss_geo.datasets.graspnet_writer import read_splits, scene_folder, scene_seed, write_dataset, write_scene
from mvss_geo.errors import ConfigError
from mvss_geo.geometry import se3_inv
from mvss_geo.synth import SynthConfig, render_scene

SIZE = (64, 48)
CFG = SynthConfig.for_domain("target")


def _write(root, **kw):
    args = dict(scenes=1, frames=3, seed=5, split="adapt", size=SIZE)
    args.update(kw)
    return write_dataset(root, CFG, **args)


def test_written_scene_reads_back_like_the_render(tmp_path):
    assert _write(tmp_path) == [0]
    seq = open_sequence(tmp_path / "scenes" / "scene_0000")
    assert isinstance(seq, GraspNetSequence) and len(seq) == 3 and seq.complete
    ref = render_scene(CFG, scene_seed(5, "target", 0), frames=3, size=SIZE)
    T_w0 = ref[0].T_world_cam
    assert np.allclose(seq.T_table_cam0, T_w0)
    for i, r in enumerate(ref):
        f = seq[i]
        assert np.array_equal(f.rgb, r.rgb)
        assert np.abs(f.depth_m - r.depth_m).max() <= 0.0005 + 1e-6  # millimetre rounding
        assert np.array_equal(f.labels, r.labels)
        assert np.allclose(f.K, r.K)
        assert np.allclose(seq.gt_poses[i], se3_inv(T_w0) @ r.T_world_cam, atol=1e-9)
    assert np.allclose(seq.gt_poses[0], np.eye(4))
    folder = scene_folder(tmp_path, 0)
    assert cv2.imread(str(folder / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    splits = read_splits(tmp_path)
    assert splits["splits"] == {"adapt": [0]} and splits["domain"] == "target" and splits["seed"] == 5
    objects = json.loads((folder / "synth.json").read_text())["objects"]
    shown = set(np.unique(np.concatenate([seq[i].labels.ravel() for i in range(3)]))) - {0}
    assert [o["label"] for o in objects] == list(range(1, len(objects) + 1)) and shown <= {o["label"] for o in objects}
    assert {o["placement"] for o in objects} == {"scatter"}


def test_clutter_scene_records_how_each_object_was_placed(tmp_path):
    cfg = SynthConfig.for_domain("clutter")
    write_dataset(tmp_path, cfg, scenes=1, frames=1, seed=0, split="adapt", size=SIZE)
    objects = json.loads((scene_folder(tmp_path, 0) / "synth.json").read_text())["objects"]
    from mvss_geo.synth import sample_scene

    scene = sample_scene(cfg, scene_seed(0, "clutter", 0))
    assert [(o["family"], o["placement"]) for o in objects] == [(o.family, o.placement) for o in scene.objects]
    assert {o["placement"] for o in objects} <= {"tray", "flat", "packed", "stack", "lean", "touch", "free"}
    assert cfg.min_objects <= len(objects) <= cfg.max_objects


def test_splits_are_disjoint_and_merged(tmp_path):
    ids = _write(tmp_path, scenes=2, frames=1, split="all")
    assert ids == [0, 1, 100, 101]
    splits = read_splits(tmp_path)["splits"]
    assert splits == {"adapt": [0, 1], "heldout": [100, 101]}
    seeds = {scene_seed(5, "target", i) for i in ids}
    assert len(seeds) == 4
    with pytest.raises(ConfigError, match="does not exist"):
        _write(tmp_path, split="train")
    with pytest.raises(ConfigError, match="other settings"):
        _write(tmp_path, frames=2)


def test_complete_scene_skipped_half_written_redone(tmp_path):
    _write(tmp_path)
    folder = scene_folder(tmp_path, 0)
    stamp = {p: p.stat().st_mtime_ns for p in folder.rglob("*.png")}
    before = {p: p.read_bytes() for p in folder.rglob("*.png")}
    assert not write_scene(tmp_path, 0, CFG, 5, 3, SIZE)  # complete: skipped
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.png")} == stamp
    # interrupted run: no COMPLETE, a missing frame and a stray temporary file
    (folder / "COMPLETE").unlink()
    (folder / "rgb" / "0002.png").unlink()
    (folder / "rgb" / ".0002.png.tmp").write_bytes(b"partial")
    assert write_scene(tmp_path, 0, CFG, 5, 3, SIZE)
    assert (folder / "COMPLETE").is_file() and not (folder / "rgb" / ".0002.png.tmp").exists()
    assert {p: p.read_bytes() for p in folder.rglob("*.png")} == before  # same bytes: deterministic
    # a complete scene made with other settings is not silently mixed in
    with pytest.raises(ConfigError, match="other settings"):
        write_scene(tmp_path, 0, CFG.replace(textures=False), 5, 3, SIZE)


def test_cli_synth_and_contact_sheet(tmp_path, capsys):
    out = tmp_path / "pre"
    rc = main(["synth", "--domain", "pretrain", "--scenes", "2", "--frames", "2", "--seed", "1", "--out", str(out),
               "--width", "64", "--height", "48", "--set", "max_objects=5"])
    assert rc == 0
    assert read_splits(out)["splits"] == {"train": [0, 1]}
    cfg = json.loads((out / "synth_config.json").read_text())
    assert cfg["max_objects"] == 5 and cfg["sensor"] is False
    tgt = tmp_path / "tgt"
    assert main(["synth", "--scenes", "1", "--frames", "2", "--out", str(tgt), "--split", "heldout",
                 "--width", "64", "--height", "48", "--no-textures", "--depth-noise", "2"]) == 0
    assert (tgt / "scenes" / "scene_0100" / "kinect" / "COMPLETE").is_file()
    sheet = tmp_path / "sheet.png"
    assert main(["contact-sheet", str(out), str(tgt), "--out", str(sheet), "--frames", "1",
                 "--tile-width", "64"]) == 0
    img = cv2.imread(str(sheet))
    assert img.shape == (3 * 48, 3 * 64, 3)  # 3 scenes x 1 frame; RGB | depth | labels
    assert main(["synth", "--out", str(tgt), "--set", "textrues=false"]) == 1
    assert "unknown option" in capsys.readouterr().err


@pytest.mark.parametrize("level", [0, 1, 6])
def test_png_levels_are_lossless(tmp_path, level):
    from mvss_geo.datasets.graspnet_writer import write_frame
    from mvss_geo.synth import SceneRenderer, camera_path, frame_rng, sample_scene

    r = SceneRenderer(sample_scene(CFG, 2), CFG, *SIZE).render(camera_path(CFG, 2, 1)[0], frame_rng(2, 0))
    write_frame(tmp_path, 7, r, png_level=level)
    rgb = cv2.imread(str(tmp_path / "rgb" / "0007.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    depth = cv2.imread(str(tmp_path / "depth" / "0007.png"), cv2.IMREAD_UNCHANGED)
    labels = cv2.imread(str(tmp_path / "label" / "0007.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(rgb, r.rgb) and np.array_equal(labels, r.labels)
    assert np.array_equal(depth, np.rint(r.depth_m * 1000).astype(np.uint16))
    assert not list(tmp_path.rglob("*.tmp"))
