"""`odometry run SEQUENCE... --out DIR`: several sequences in a process pool, a broken one reported
without stopping the others."""
from __future__ import annotations

import json
import shutil

from mvss_geo.trajectory_io import read_tum
from odometry.cli import main as odometry


def test_run_over_sequences_with_a_broken_one(make_7scenes, tmp_path, capsys):
    seven = make_7scenes(numbers=(0, 1, 2, 3))
    good = [tmp_path / "kitchen", tmp_path / "office"]
    for g in good:
        shutil.copytree(seven, g)
    broken = tmp_path / "broken"
    shutil.copytree(seven, broken)
    (broken / "frame-000002.depth.png").write_bytes(b"not a png")
    out = tmp_path / "trajectories"
    rc = odometry(["run", str(good[0]), str(broken), str(good[1]), "--backend", "rgbd", "--out", str(out),
                   "--jobs", "2", "--open3d-threads", "1", "--no-progress"])
    assert rc == 1
    text = capsys.readouterr().out
    assert "broken: FAILED" in text and "2 of 3 sequences tracked" in text
    for g in good:
        ts, _ = read_tum(out / f"{g.name}.txt")
        assert len(ts) == 4
        assert json.loads((out / f"{g.name}.report.json").read_text())["frames"] == 4
        assert (out / f"{g.name}.txt.run.json").is_file()
    assert not (out / "broken.txt").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert [s["name"] for s in summary["sequences"]] == ["kitchen", "broken", "office"]
    assert [s["status"] for s in summary["sequences"]] == ["finished", "failed", "finished"]
    assert "frame-000002.depth.png" in summary["sequences"][1]["error"] and summary["failed"] == 1
    # the same trajectory as a single-sequence run (bit for bit with one Open3D thread)
    single = tmp_path / "single.txt"
    assert odometry(["run", str(good[0]), "--backend", "rgbd", "--out", str(single), "--open3d-threads", "1",
                     "--no-progress"]) == 0
    assert read_tum(single)[1].tolist() == read_tum(out / "kitchen.txt")[1].tolist()


def test_run_over_sequences_refuses_clashing_names_and_a_report_file(make_7scenes, tmp_path, capsys):
    seven = make_7scenes(numbers=(0, 1))
    (tmp_path / "b").mkdir()
    shutil.copytree(seven, tmp_path / "b" / "seven")
    assert odometry(["run", str(seven), str(tmp_path / "b" / "seven"), "--out", str(tmp_path / "o")]) == 1
    assert "would both write seven.txt" in capsys.readouterr().err
    assert odometry(["run", str(seven), str(tmp_path / "b" / "seven"), "--out", str(tmp_path / "o"),
                     "--report", str(tmp_path / "r.json")]) == 1
    assert "NAME.report.json" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
