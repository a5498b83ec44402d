"""`odometry run / compare / backends` on a few real frames written in the 7-Scenes layout."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from mvss_geo.trajectory_io import read_tum
from odometry.cli import main
from odometry.pipeline import parse_backend_specs, parse_options
from odometry_helpers import small_frame


@pytest.fixture(scope="module")
def small_7scenes(shared_data, tmp_path_factory):
    from mvss_geo.datasets import open_sequence

    kitchen = open_sequence(shared_data / "7scenes-redkitchen")
    root = tmp_path_factory.mktemp("seven")
    for n in range(0, 16, 2):
        f = small_frame(kitchen, n, 4)
        cv2.imwrite(str(root / f"frame-{n:06d}.color.png"), f.rgb[..., ::-1])
        cv2.imwrite(str(root / f"frame-{n:06d}.depth.png"), np.round(f.depth_m * 1000).astype(np.uint16))
        np.savetxt(root / f"frame-{n:06d}.pose.txt", f.T_world_cam)
    np.savetxt(root / "camera-intrinsics.txt", f.K)
    return root


def test_run_writes_tum_and_report(small_7scenes, tmp_path, capsys):
    out, rep = tmp_path / "traj.txt", tmp_path / "report.json"
    rc = main(["run", str(small_7scenes), "--backend", "rgbd", "--out", str(out), "--report", str(rep),
               "--start", "1", "--no-progress", "-o", "method=Hybrid"])
    assert rc == 0
    ts, T = read_tum(out)
    assert len(ts) == 7 and np.all(np.diff(ts) > 0)
    evo = pytest.importorskip("evo.tools.file_interface")
    assert evo.read_tum_trajectory_file(str(out)).num_poses == 7  # evo reads it too
    r = json.loads(rep.read_text())
    assert r["frames"] == 7 and r["unreliable"] == [] and r["metrics"]["ate_m"]["rmse"] < 0.02
    assert r["depth_gaps_filled"] is False
    assert "ATE rmse" in capsys.readouterr().out


def test_compare_table_json_markdown_plots(small_7scenes, tmp_path, capsys):
    rc = main(["compare", str(small_7scenes), "--backends", "rgbd(method=Intensity),kiss(voxel_size=0.03)",
               "--out", str(tmp_path / "cmp"), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "ATE rmse" in text and "rgbd(method=Intensity)" in text
    res = json.loads((tmp_path / "cmp" / "results.json").read_text())
    assert [r["label"] for r in res["results"]] == ["rgbd(method=Intensity)", "kiss(voxel_size=0.03)"]
    assert all(r["ate_rmse_m"] < 0.05 for r in res["results"])
    assert (tmp_path / "cmp" / "table.md").read_text().count("|") > 20
    assert (tmp_path / "cmp" / "plot_all.png").stat().st_size > 1000


def test_unknown_backend_is_an_error_exit(small_7scenes, tmp_path, capsys):
    rc = main(["run", str(small_7scenes), "--backend", "nope", "--out", str(tmp_path / "t.txt"), "--no-progress"])
    assert rc == 1 and "unknown pose backend" in capsys.readouterr().err
    assert not (tmp_path / "t.txt").exists()


def test_backends_lists_names(capsys):
    assert main(["backends"]) == 0
    names = capsys.readouterr().out.split()
    assert {"rgbd", "icp", "kiss", "model", "posegraph"} <= set(names)


def test_option_parsing():
    assert parse_options(["a=1", "b=[20,10,5]", "c=Intensity", "d=true"]) == {
        "a": 1, "b": [20, 10, 5], "c": "Intensity", "d": True}
    specs = parse_backend_specs("rgbd,posegraph(keyframe_every=10;frontend=icp),kiss")
    assert specs[1] == ("posegraph(keyframe_every=10;frontend=icp)", "posegraph",
                        {"keyframe_every": 10, "frontend": "icp"})
