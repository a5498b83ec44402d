"""Readers on the real files in ../shared/data and on tiny fixtures in the real formats; every bad input."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from conftest import tiny_rgbd, write_gray, write_rgb
from mvss_geo.datasets import (FolderSequence, GraspNetSequence, SevenScenesSequence, SubsetSequence, TUMSequence,
                               detect_layout, open_sequence)
from mvss_geo.datasets.tum import associate
from mvss_geo.errors import ConfigError, DataError


# ------------------------------------------------------------------ real data
def test_7scenes_redkitchen(shared_data):
    seq = open_sequence(shared_data / "7scenes-redkitchen")
    assert isinstance(seq, SevenScenesSequence)
    assert len(seq) == 300 and seq.frame_folder.name == "frames"
    np.testing.assert_allclose(seq.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    np.testing.assert_allclose(seq.timestamps[:3], [0, 1 / 30, 2 / 30])
    assert seq.frame_names[121] == "frame-000121"
    f = seq[5]
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth_m.dtype == np.float32 and f.depth_m.shape == (480, 640)
    raw = cv2.imread(str(shared_data / "7scenes-redkitchen/frames/frame-000005.depth.png"), cv2.IMREAD_UNCHANGED)
    valid = (raw > 0) & (raw < 65535)
    np.testing.assert_array_equal(f.depth_m > 0, valid)  # 0 and 65535 are invalid
    np.testing.assert_allclose(f.depth_m[valid], raw[valid] / 1000.0, rtol=1e-6)
    assert seq.gt_poses.shape == (300, 4, 4)
    np.testing.assert_allclose(f.T_world_cam, np.loadtxt(shared_data / "7scenes-redkitchen/frames/frame-000005.pose.txt"))
    # the documented ground-truth glitch between 121 and 122 is visible (36 mm)
    jump = np.linalg.norm(seq.gt_poses[122, :3, 3] - seq.gt_poses[121, :3, 3])
    assert 0.03 < jump < 0.04


def test_tote_sample_non_contiguous(shared_data):
    seq = open_sequence(shared_data / "tote-sample")
    assert isinstance(seq, SevenScenesSequence) and len(seq) == 50
    assert seq.frame_names[0] == "frame-000015" and seq.frame_names[-1] == "frame-000113"
    np.testing.assert_array_equal(seq.frame_numbers, np.arange(15, 114, 2))
    np.testing.assert_allclose(seq.timestamps, np.arange(15, 114, 2) / 30.0)
    assert seq.K[0, 0] == pytest.approx(615.1951904296875)
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4), atol=1e-9)
    d = seq[-1].depth_m
    assert 0.2 < np.median(d[d > 0]) < 0.8  # close range
    assert len(open_sequence(shared_data / "tote-sample", fps=15.0).timestamps) == 50
    assert open_sequence(shared_data / "tote-sample", fps=15.0).timestamps[0] == pytest.approx(1.0)


def test_ucn_demo_folder(shared_data):
    seq = open_sequence(shared_data / "ucn-demo")
    assert isinstance(seq, FolderSequence) and len(seq) == 9
    np.testing.assert_allclose(seq.K, [[612.937, 0, 322.549], [0, 613.173, 248.158], [0, 0, 1]])
    assert seq.gt_poses is None
    f = seq[8]
    assert f.name == "000008" and f.rgb.shape == (480, 640, 3)
    raw = cv2.imread(str(shared_data / "ucn-demo/000008-depth.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(f.depth_m, raw / 1000.0, rtol=1e-6)
    assert open_sequence(shared_data / "ucn-demo", depth_scale=500.0)[8].depth_m.max() == pytest.approx(raw.max() / 500)


def test_detect_layout_of_shared_folders(shared_data):
    assert detect_layout(shared_data / "7scenes-redkitchen") == "7scenes"
    assert detect_layout(shared_data / "7scenes-redkitchen" / "frames") == "7scenes"
    assert detect_layout(shared_data / "tote-sample") == "7scenes"
    assert detect_layout(shared_data / "ucn-demo") == "folder"
    with pytest.raises(DataError, match="looked for") as e:
        detect_layout(shared_data / "tum-trajectories")
    assert "rgb.txt" in str(e.value) and "frame-NNNNNN.depth.png" in str(e.value)


def test_7scenes_frames_subfolder_reads_K_from_parent(shared_data):
    seq = open_sequence(shared_data / "7scenes-redkitchen" / "frames")
    assert len(seq) == 300 and seq.K[0, 0] == 585


# ----------------------------------------------------------------- fixtures
def test_7scenes_fixture_and_lazy_loading(make_7scenes, monkeypatch):
    root = make_7scenes(numbers=(4, 7, 10), sub="frames", ext="jpg")
    seq = open_sequence(root)
    assert len(seq) == 3 and seq.frame_names == ["frame-000004", "frame-000007", "frame-000010"]
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], [0.04, 0.07, 0.10])
    calls = []
    import mvss_geo.datasets.base as base

    real = base.read_color
    monkeypatch.setattr(base, "read_color", lambda p: calls.append(p) or real(p))
    assert calls == []  # opening reads no image
    f = seq[-1]
    assert len(calls) == 1 and calls[0].name == "frame-000010.color.jpg"
    assert f.depth_m[0, 0] == 0 and f.depth_m[20, 20] == pytest.approx(1.0)
    with pytest.raises(IndexError):
        seq[3]
    sub = SubsetSequence(seq, [2, 0])
    assert sub.frame_names == ["frame-000010", "frame-000004"] and sub[0].name == "frame-000010"


def test_7scenes_65535_and_missing_pose(make_7scenes):
    root = make_7scenes(numbers=(0, 1))
    d = np.full((24, 32), 65535, np.uint16)
    d[:, :5] = 1234
    write_gray(root / "frame-000001.depth.png", d)
    (root / "frame-000000.pose.txt").unlink()
    (root / "frame-000001.pose.txt").write_text("inf inf inf inf\n" * 4)
    seq = open_sequence(root)
    f = seq[1]
    assert np.all(f.depth_m[:, 5:] == 0) and f.depth_m[0, 0] == pytest.approx(1.234)
    assert seq.gt_poses is None and f.T_world_cam is None  # no frame has a usable pose


def test_tum_fixture(make_tum):
    root = make_tum()
    seq = open_sequence(root)
    assert isinstance(seq, TUMSequence) and len(seq) == 3  # the lone depth image is not a frame
    np.testing.assert_allclose(seq.K, [[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1]])  # fr1 from the name
    f = seq[1]
    assert f.depth_m[20, 20] == pytest.approx(1.0) and f.depth_m[0, 0] == 0  # factor 5000
    assert f.timestamp == pytest.approx(1305031102.0 + 1 / 30)
    # ground truth: nearest pose at 100 Hz; tx = 0.1 * (t - t0 + 0.5)
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], 0.1 * (np.arange(3) / 30 + 0.5), atol=0.0011)
    K = np.array([[100.0, 0, 16], [0, 100.0, 12], [0, 0, 1]])
    assert open_sequence(root, K=K).K[0, 0] == 100.0


def test_tum_association_rules():
    a = np.array([0.0, 0.1, 0.11])
    b = np.array([0.005, 0.104, 0.5])
    # candidates (diff): (0,0) .005, (1,1) .004, (2,1) .006; greedy by diff, each image once: 0.11 loses b[1]
    assert associate(a, b, 0.02) == [(0, 0), (1, 1)]
    assert associate(b, a, 0.02) == [(0, 0), (1, 1)]
    assert associate(a, b, 0.001) == []


def test_tum_errors(make_tum):
    root = make_tum()
    with pytest.raises(DataError, match="no colour/depth pair"):
        TUMSequence(root, max_dt=0.001)
    (root / "rgb.txt").write_text("1305031102.0\n")
    with pytest.raises(DataError, match=r"rgb.txt:1: expected 'timestamp filename'"):
        TUMSequence(root)
    (root / "rgb.txt").write_text("# nothing\n")
    with pytest.raises(DataError, match="empty sequence"):
        TUMSequence(root)
    (root / "rgb.txt").write_text("1305031102.000000 rgb/missing.png\n")
    with pytest.raises(DataError, match="missing.png: listed in"):
        TUMSequence(root)


def test_tum_default_K_for_unnamed_folder(tmp_path, make_tum):
    root = make_tum(name="some_recording")
    assert open_sequence(root).K[0, 0] == 525.0


def test_graspnet_fixture_paths_and_poses(make_graspnet):
    root = make_graspnet()
    scene = root / "scenes" / "scene_0003"
    for p, kw in [(root, {"scene": 3}), (scene, {}), (scene / "kinect", {})]:
        seq = open_sequence(p, **kw)
        assert isinstance(seq, GraspNetSequence) and len(seq) == 2 and seq.name == "scene_0003/kinect"
    assert detect_layout(root) == detect_layout(scene) == detect_layout(scene / "kinect") == "graspnet"
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4))  # camera 0 is the world
    np.testing.assert_allclose(seq.gt_poses[1, 0, 3], 0.01)
    np.testing.assert_allclose(seq.T_table_cam0, np.eye(4))
    assert not seq.complete and seq.frame_names == ["0000", "0001"]
    f = seq[1]
    assert f.rgb.shape == (720, 1280, 3) and f.labels.dtype == np.int32 and set(np.unique(f.labels)) == {0, 3}
    assert f.depth_m[0, 1279] == pytest.approx(0.701)
    with pytest.raises(DataError, match="pass scene="):
        GraspNetSequence(root)
    with pytest.raises(DataError, match="scene_0007"):
        GraspNetSequence(root, scene=7)
    with pytest.raises(DataError, match="camera must be"):
        GraspNetSequence(scene, camera="zed")


def test_graspnet_eval_crop_moves_K_with_pixels(make_graspnet):
    root = make_graspnet()
    full = GraspNetSequence(root, scene=3)
    crop = GraspNetSequence(root, scene=3, eval_crop=True)
    f, c = full[0], crop[0]
    assert c.rgb.shape == (480, 640, 3) and c.depth_m.shape == c.labels.shape == (480, 640)
    # K: crop 160 px, then scale 2/3 with the pixel-centre convention
    s = 2 / 3
    np.testing.assert_allclose(crop.K, [[631.5 * s, 0, (638.4 - 160 + 0.5) * s - 0.5],
                                        [0, 631.2 * s, (366.5 + 0.5) * s - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(c.K, crop.K)
    # a 3D point projects onto the same scene content in both: the label box and depth edge
    # (depth edge at full column 640 -> cropped column (640 - 160) * 2/3 = 320)
    assert c.depth_m[:, 319].max() == 0 and c.depth_m[:, 320].min() > 0
    assert set(np.unique(c.labels)) == {0, 3}  # nearest: no blended label values
    ys, xs = np.nonzero(c.labels)
    assert xs.min() == round((320 - 160) * s) and ys.min() == round(180 * s)
    # colour is the crop, resized: the red ramp (x % 256) at full x = 160 + 1.5 * u + 0.25
    assert abs(int(c.rgb[100, 10, 0]) - ((160 + 15) % 256)) <= 2


def test_graspnet_complete_marker_and_optional_labels(make_graspnet):
    root = make_graspnet(labels=False, complete=True, poses=False)
    seq = GraspNetSequence(root, scene=3)
    assert seq.complete and seq.gt_poses is None and seq[0].labels is None
    with pytest.raises(DataError, match="eval_crop needs 1280x720"):
        GraspNetSequence(make_graspnet_small(root), eval_crop=True)[0]


def make_graspnet_small(root):
    cam = root / "scenes" / "scene_0004" / "kinect"
    rgb, depth = tiny_rgbd()
    write_rgb(cam / "rgb" / "0000.png", rgb)
    write_gray(cam / "depth" / "0000.png", depth)
    np.save(cam / "camK.npy", np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]))
    return cam


def test_graspnet_bad_metadata(make_graspnet):
    root = make_graspnet()
    cam = root / "scenes" / "scene_0003" / "kinect"
    np.save(cam / "camera_poses.npy", np.tile(np.eye(4), (1, 1, 1)))
    with pytest.raises(DataError, match="1 poses but frame 0001"):
        GraspNetSequence(cam)
    np.save(cam / "camK.npy", np.zeros((3, 3)))
    with pytest.raises(DataError, match="camK.npy.*not invertible"):
        GraspNetSequence(cam)
    (cam / "camK.npy").unlink()
    with pytest.raises(DataError, match="camK.npy: missing intrinsics"):
        GraspNetSequence(cam)


def test_folder_variants(tmp_path):
    for style in ("dash", "subdirs"):
        root = tmp_path / style
        for n in (3, 5):
            rgb, depth = tiny_rgbd(seed=n)
            if style == "dash":
                write_rgb(root / f"{n:06d}-color.png", rgb)
                write_gray(root / f"{n:06d}-depth.png", depth)
            else:
                write_rgb(root / "color" / f"{n:06d}.png", rgb)
                write_gray(root / "depth" / f"{n:06d}.png", depth)
        (root / "camera_params.json").write_text(json.dumps({"fx": 30, "fy": 31, "x_offset": 16, "y_offset": 12,
                                                              "depth_scale": 2000}))
        seq = open_sequence(root)
        assert isinstance(seq, FolderSequence) and seq.frame_names == ["000003", "000005"]
        assert seq.K[1, 1] == 31 and seq[0].depth_m[20, 20] == pytest.approx(0.5)
        np.testing.assert_allclose(seq.timestamps, [0.1, 1 / 6])
    with pytest.raises(DataError, match="lack key 'fy'"):
        (root / "camera_params.json").write_text(json.dumps({"fx": 30}))
        open_sequence(root)
    (root / "camera_params.json").unlink()
    with pytest.raises(DataError, match="no intrinsics: pass K="):
        open_sequence(root)
    assert open_sequence(root, K=np.diag([30.0, 30.0, 1.0])).K[0, 0] == 30


# --------------------------------------------------------------- bad inputs
def test_missing_partner(make_7scenes):
    root = make_7scenes()
    (root / "frame-000001.depth.png").unlink()
    with pytest.raises(DataError, match=r"frame-000001.color.png: colour image has no depth partner"):
        open_sequence(root)
    root2 = make_7scenes(numbers=(0, 1, 2))
    (root2 / "frame-000002.color.png").unlink()
    with pytest.raises(DataError, match=r"frame-000002.depth.png: depth image has no colour partner"):
        open_sequence(root2)


def test_depth_not_16bit(make_7scenes):
    root = make_7scenes()
    write_gray(root / "frame-000001.depth.png", np.full((24, 32), 100, np.uint8))
    seq = open_sequence(root)
    seq[0]
    with pytest.raises(DataError, match=r"frame-000001.depth.png: depth image must be 16-bit"):
        seq[1]


def test_size_mismatch(make_7scenes):
    root = make_7scenes()
    write_gray(root / "frame-000002.depth.png", np.full((12, 16), 100, np.uint16))
    with pytest.raises(DataError, match=r"frame-000002.depth.png: depth is 16x12 but colour .* is 32x24"):
        open_sequence(root)[2]


def test_unreadable_image(make_7scenes):
    root = make_7scenes()
    (root / "frame-000000.color.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DataError, match=r"frame-000000.color.png: unreadable image"):
        open_sequence(root)[0]
    (root / "frame-000001.color.png").write_bytes(b"")
    with pytest.raises(DataError, match=r"frame-000001.color.png: unreadable image"):
        open_sequence(root)[1]


def test_missing_and_invalid_K(make_7scenes):
    root = make_7scenes(K=False)
    with pytest.raises(DataError, match="no intrinsics: looked for camera-intrinsics.txt, intrinsics.K.txt"):
        open_sequence(root)
    (root / "intrinsics.K.txt").write_text("0 0 0\n0 0 0\n0 0 1\n")
    with pytest.raises(DataError, match=r"intrinsics.K.txt: intrinsics are not invertible"):
        open_sequence(root)
    (root / "intrinsics.K.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"intrinsics.K.txt: intrinsics must hold 9 numbers"):
        open_sequence(root)
    (root / "intrinsics.K.txt").write_text("a b c\n")
    with pytest.raises(DataError, match=r"intrinsics.K.txt: cannot read intrinsics"):
        open_sequence(root)
    with pytest.raises(DataError, match="K option: intrinsics must be 3x3"):
        open_sequence(root, K=np.eye(2))
    assert open_sequence(root, K=np.diag([30.0, 30.0, 1.0])).K[0, 0] == 30


def test_empty_and_unknown(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no known RGB-D layout"):
        open_sequence(tmp_path / "empty")
    with pytest.raises(DataError, match="no frame-NNNNNN.depth.png files"):
        SevenScenesSequence(tmp_path / "empty")
    with pytest.raises(DataError, match="no such file or folder"):
        open_sequence(tmp_path / "nope")
    (tmp_path / "f.txt").write_text("x")
    with pytest.raises(DataError, match="this is a file"):
        open_sequence(tmp_path / "f.txt")
    with pytest.raises(ConfigError, match="unknown layout 'kitti'"):
        open_sequence(tmp_path / "empty", layout="kitti")
    g = tmp_path / "g" / "kinect"
    (g / "rgb").mkdir(parents=True)
    (g / "depth").mkdir()
    with pytest.raises(DataError, match="empty GraspNet camera folder"):
        open_sequence(g.parent)


def test_unknown_option_is_config_error(make_7scenes):
    root = make_7scenes()
    with pytest.raises(ConfigError, match="takes no option\\(s\\) eval_crop"):
        open_sequence(root, eval_crop=True)


def test_tiny_frame_helper(make_frame):
    f = make_frame(seed=3)
    assert f.depth_m.dtype == np.float32 and f.depth_m[0, 0] == 0 and f.labels.max() == 1
    assert f.timestamp == 3.0 and f.valid_depth.sum() == 24 * 32 - 1
