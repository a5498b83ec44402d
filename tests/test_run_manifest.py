"""Run manifests (mvss_geo.run_manifest), output-path checks, --intrinsics parsing and TUM time order."""
from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest

from mvss_geo.command_line import check_output_path, parse_intrinsics
from mvss_geo.errors import ConfigError, DataError, TrajectoryError
from mvss_geo.run_manifest import (MANIFEST_NAME, RunFolderError, file_input, prepare_run_dir, prepare_run_file,
                                   read_manifest, sequence_fingerprint)


def snapshot(folder):
    """{relative path: bytes} of every file under `folder`."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_new_folder_is_claimed_then_finished(tmp_path):
    out = tmp_path / "run"
    rec = prepare_run_dir(out, "mvss segment", {"a": 1}, {"lr": 0.1})
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "running" and m["inputs"] == {"a": 1} and not rec.resumed
    rec.finish(frames=3)
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "finished" and m["results"] == {"frames": 3}


def test_same_inputs_resume_and_other_inputs_touch_nothing(tmp_path):
    out = tmp_path / "run"
    with prepare_run_dir(out, "mvss adapt", {"seq": {"path": "/a", "fingerprint": "f1"}}, {"lr": 0.1, "gap": 3}):
        (out / "checkpoint.pt").write_bytes(b"weights")
    # the same content under another path resumes (paths are recorded, not compared)
    rec = prepare_run_dir(out, "mvss adapt", {"seq": {"path": "/b", "fingerprint": "f1"}}, {"lr": 0.1, "gap": 3})
    assert rec.resumed and read_manifest(out / MANIFEST_NAME)["runs"] == 2
    rec.finish()
    before = snapshot(out)
    with pytest.raises(RunFolderError) as e:
        prepare_run_dir(out, "mvss adapt", {"seq": {"path": "/c", "fingerprint": "f2"}}, {"lr": 0.2, "gap": 3})
    msg = str(e.value)
    assert "seq content (run: /b, now: /c)" in msg and "options.lr (run: 0.1, now: 0.2)" in msg
    assert "gap" not in msg and "--overwrite" in msg and "\n" not in msg
    assert snapshot(out) == before
    with pytest.raises(RunFolderError, match="mvss adapt"):  # another command into the folder
        prepare_run_dir(out, "mvss segment", {"seq": {"path": "/b", "fingerprint": "f1"}}, {"lr": 0.1, "gap": 3})
    assert snapshot(out) == before


def test_overwrite_clears_a_run_folder_only(tmp_path):
    out = tmp_path / "run"
    prepare_run_dir(out, "mvss segment", {"a": 1}, {}).finish()
    (out / "labels").mkdir()
    (out / "labels" / "old.png").write_bytes(b"x")
    rec = prepare_run_dir(out, "mvss segment", {"a": 2}, {}, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_NAME] and rec.record["inputs"] == {"a": 2}
    # a folder that is not a run folder is never written into, not even with overwrite
    user = tmp_path / "photos"
    user.mkdir()
    (user / "holiday.jpg").write_bytes(b"jpeg")
    for overwrite in (False, True):
        with pytest.raises(RunFolderError, match="not a run folder"):
            prepare_run_dir(user, "mvss segment", {}, {}, overwrite=overwrite)
    assert snapshot(user) == {"holiday.jpg": b"jpeg"}
    with pytest.raises(ConfigError, match="is a file"):
        prepare_run_dir(user / "holiday.jpg", "mvss segment", {}, {})


def test_a_failing_run_is_marked_failed(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(DataError):
        with prepare_run_dir(out, "mvss segment", {}, {}):
            raise DataError("frame-000003.depth.png: unreadable image")
    m = read_manifest(out / MANIFEST_NAME)
    assert m["status"] == "failed" and "frame-000003.depth.png" in m["error"]
    # it wrote nothing but its manifest, so any run may take the folder (a corrected option, say)
    rec = prepare_run_dir(out, "mvss segment", {"other": 1}, {})
    assert rec.status == "running" and not rec.resumed
    (out / "labels").mkdir()
    with pytest.raises(RunFolderError):
        prepare_run_dir(out, "mvss segment", {"other": 2}, {})


def test_file_run_keeps_its_manifest_beside_the_file(tmp_path):
    out = tmp_path / "traj.txt"
    with prepare_run_file(out, "odometry run", {"s": 1}, {"backend": "rgbd"}):
        out.write_text("old")
    assert read_manifest(tmp_path / "traj.txt.run.json")["status"] == "finished"
    with pytest.raises(RunFolderError, match="options.backend"):
        prepare_run_file(out, "odometry run", {"s": 1}, {"backend": "icp"})
    assert out.read_text() == "old"
    old_manifest = (tmp_path / "traj.txt.run.json").read_bytes()
    with pytest.raises(DataError):  # a replacing run that fails leaves the earlier file and manifest
        with prepare_run_file(out, "odometry run", {"s": 1}, {"backend": "icp"}, overwrite=True):
            raise DataError("bad frame")
    assert out.read_text() == "old" and (tmp_path / "traj.txt.run.json").read_bytes() == old_manifest
    with prepare_run_file(out, "odometry run", {"s": 1}, {"backend": "icp"}, overwrite=True):
        out.write_text("new")
    assert read_manifest(tmp_path / "traj.txt.run.json")["options"]["backend"] == "icp"
    # a file no run of this tool wrote (a reference trajectory, say) is replaced only with overwrite
    gt = tmp_path / "groundtruth.txt"
    gt.write_text("1 0 0 0 0 0 0 1\n")
    with pytest.raises(RunFolderError, match="not written by a run"):
        prepare_run_file(gt, "odometry run", {}, {})
    assert gt.read_text() == "1 0 0 0 0 0 0 1\n"


def test_sequence_fingerprint_follows_content_not_place(make_7scenes, tmp_path):
    import shutil

    from mvss_geo.datasets import SubsetSequence, open_sequence

    root = make_7scenes(numbers=(0, 1, 2, 3))
    fp = sequence_fingerprint(open_sequence(root))
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)  # new paths and file times, same bytes
    assert sequence_fingerprint(open_sequence(copy))["fingerprint"] == fp["fingerprint"]
    assert sequence_fingerprint(SubsetSequence(open_sequence(copy), [0, 1]))["fingerprint"] != fp["fingerprint"]
    assert (sequence_fingerprint(open_sequence(copy, K=np.diag([31.0, 30.0, 1.0]) + np.array(
        [[0, 0, 16], [0, 0, 12], [0, 0, 0]])))["fingerprint"] != fp["fingerprint"])
    # a sampled frame rewritten with the same size, and a frame file of another size
    depth = copy / "frame-000000.depth.png"
    data = bytearray(depth.read_bytes())
    data[-20] ^= 0xFF
    depth.write_bytes(bytes(data))
    assert sequence_fingerprint(open_sequence(copy))["fingerprint"] != fp["fingerprint"]
    with pytest.raises(DataError, match="cannot read"):
        file_input(tmp_path / "missing.pt")


def test_output_path_checks(tmp_path, monkeypatch):
    f = tmp_path / "a.txt"
    f.write_text("x")
    assert check_output_path(tmp_path / "new" / "deeper" / "t.txt", "file") == tmp_path / "new" / "deeper" / "t.txt"
    with pytest.raises(ConfigError, match=r"^--report .*: is a folder; give a file name$"):
        check_output_path(tmp_path, "file", "--report")
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        check_output_path(f, "folder")
    with pytest.raises(ConfigError, match="a.txt is a file, not a folder"):
        check_output_path(f / "sub" / "t.txt", "file")
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(tmp_path) else real_access(p, mode))
    with pytest.raises(ConfigError, match="is not writable"):
        check_output_path(tmp_path / "out", "folder")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(ConfigError, match="not writable"):
            check_output_path(ro / "t.txt", "file")
    finally:
        ro.chmod(0o700)


def test_parse_intrinsics(tmp_path):
    K = parse_intrinsics("500,510,320,240")
    assert K.tolist() == [[500, 0, 320], [0, 510, 240], [0, 0, 1]]
    (tmp_path / "k.json").write_text(json.dumps({"fx": 500, "fy": 510, "x_offset": 320, "y_offset": 240}))
    assert np.array_equal(parse_intrinsics(str(tmp_path / "k.json")), K)
    (tmp_path / "k3.json").write_text(json.dumps({"K": K.tolist()}))
    assert np.array_equal(parse_intrinsics(str(tmp_path / "k3.json")), K)
    for bad, match in (("500,510,320", "no such file"), ("500,a,320,240", "four numbers"),
                       ("0,510,320,240", "focal lengths")):
        with pytest.raises(ConfigError, match=match):
            parse_intrinsics(bad)
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 1}))
    with pytest.raises(ConfigError, match="needs fx, fy, cx, cy"):
        parse_intrinsics(str(tmp_path / "bad.json"))


def _tum_lines(stamps):
    return "".join(f"{t} {0.1 * i} 0 0 0 0 0 1\n" for i, t in enumerate(stamps))


def test_tum_time_order_sorted_with_warning_and_repeats_refused(tmp_path, caplog):
    from mvss_geo.trajectory_io import read_tum

    p = tmp_path / "est.txt"
    p.write_text("# header\n" + _tum_lines([1.0, 3.0, 2.0, 4.0]))
    with caplog.at_level(logging.WARNING):
        ts, T = read_tum(p)
    assert ts.tolist() == [1.0, 2.0, 3.0, 4.0] and T[1][0, 3] == pytest.approx(0.2)
    assert "est.txt:4: timestamp 2.000000 is earlier" in caplog.text and "sorted" in caplog.text
    with pytest.raises(TrajectoryError, match="est.txt:4"):
        read_tum(p, sort=False)
    p.write_text("# header\n" + _tum_lines([1.0, 2.0, 2.0, 3.0]))
    with pytest.raises(TrajectoryError, match=r"timestamp 2\.000000 appears on lines 3, 4"):
        read_tum(p)
