"""Atomic writers and the `odometry eval` command."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from mvss_geo.errors import DataError
from mvss_geo.io_utils import (atomic_imwrite, atomic_open, atomic_save_npy, atomic_write_bytes, atomic_write_json,
                               atomic_write_text)
from odometry.cli import main as odometry_main


def test_atomic_writers(tmp_path):
    p = atomic_write_text(tmp_path / "a" / "b.txt", "hello")
    assert p.read_text() == "hello"
    atomic_write_bytes(p, b"again")
    assert p.read_bytes() == b"again"
    j = atomic_write_json(tmp_path / "r.json", {"x": np.float32(1.5), "a": np.arange(3), "p": tmp_path})
    assert json.loads(j.read_text()) == {"x": 1.5, "a": [0, 1, 2], "p": str(tmp_path)}
    n = atomic_save_npy(tmp_path / "k.npy", np.eye(3))
    np.testing.assert_array_equal(np.load(n), np.eye(3))
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    img = atomic_imwrite(tmp_path / "c.png", rgb)
    assert cv2.imread(str(img))[0, 0].tolist() == [0, 0, 200]  # OpenCV reads BGR: red is last
    d = atomic_imwrite(tmp_path / "d.png", np.full((4, 5), 65535, np.uint16))
    assert cv2.imread(str(d), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert sorted(x.name for x in tmp_path.iterdir() if x.name.startswith(".")) == []  # no temporaries left


def test_interrupted_write_keeps_old_file(tmp_path):
    p = atomic_write_text(tmp_path / "keep.txt", "old")
    with pytest.raises(RuntimeError):
        with atomic_open(p, "w") as fh:
            fh.write("new, half")
            raise RuntimeError("crash")
    assert p.read_text() == "old" and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "x.json", {"f": object()})
    assert not (tmp_path / "x.json").exists() and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(DataError, match="cannot encode"):
        atomic_imwrite(tmp_path / "x.png", np.zeros((3, 3, 7), np.uint8))


def test_odometry_eval_cli(shared_data, tmp_path, capsys):
    gt = shared_data / "tum-trajectories/freiburg1_xyz-groundtruth.txt"
    est = shared_data / "tum-trajectories/freiburg1_xyz-rgbdslam.txt"
    rc = odometry_main(["eval", str(gt), str(est), "--plot", str(tmp_path / "p.png"), "--json", str(tmp_path / "r.json")])
    out = capsys.readouterr().out
    assert rc == 0 and "rmse 0.013470" in out and "matched poses: 785" in out
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["ate_m"]["rmse"] == pytest.approx(0.0134700888, abs=1e-9) and res["rpe"]["delta_frames"] == 1
    png = cv2.imread(str(tmp_path / "p.png"))
    assert png is not None and png.shape[0] > 200
    rc = odometry_main(["eval", str(gt), str(est), "--align", "sim3", "--delta", "5"])
    out = capsys.readouterr().out
    assert rc == 0 and "rmse 0.013389" in out and "scale: 1.008" in out


def test_odometry_eval_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    rc = odometry_main(["eval", str(bad), str(bad)])
    err = capsys.readouterr().err
    assert rc == 1 and "odometry eval: error:" in err and "bad.txt:1: expected 8 columns" in err
    rc = odometry_main(["eval", str(tmp_path / "none.txt"), str(bad)])
    assert rc == 1 and "trajectory file not found" in capsys.readouterr().err
