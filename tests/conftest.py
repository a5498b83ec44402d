"""Shared fixtures: the real data in ../shared/data (skipped cleanly where absent) and writers of
tiny RGB-D fixtures in the real on-disk formats (7-Scenes, TUM, GraspNet, plain folder)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import os

SHARED_DATA = Path(os.environ.get("MVSS_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


def load_benchmark(name: str):
    """The script benchmarks/NAME.py imported as a module (registered in sys.modules: dataclasses look their
    module up there)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (relative to the repository root); skips the test where it is absent."""
    if not (SHARED_DATA / "README.md").is_file():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


def tiny_rgbd(h: int = 24, w: int = 32, seed: int = 0, depth_mm: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 h x w x 3, depth uint16 mm with a few zero holes): a plane with a box in front."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), depth_mm, np.uint16)
    depth[h // 4: h // 2, w // 4: w // 2] = depth_mm - 200
    depth[0, 0] = 0
    return rgb, depth


def tiny_frame(h: int = 24, w: int = 32, seed: int = 0, name: str = "f0"):
    """An RGBDFrame of `tiny_rgbd` (depth in metres) with a K centred on the image and box labels."""
    from mvss_geo.frame import RGBDFrame

    rgb, depth_mm = tiny_rgbd(h, w, seed)
    K = np.array([[w * 0.9, 0, (w - 1) / 2], [0, w * 0.9, (h - 1) / 2], [0, 0, 1]])
    labels = (depth_mm < depth_mm.max()).astype(np.int32) * (depth_mm > 0)
    return RGBDFrame(rgb=rgb, depth_m=depth_mm / 1000.0, K=K, timestamp=float(seed), labels=labels, name=name)


@pytest.fixture
def make_frame():
    """make_frame(h=24, w=32, seed=0) -> a tiny RGBDFrame (see `tiny_frame`)."""
    return tiny_frame


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), rgb[..., ::-1])


def write_gray(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


@pytest.fixture
def make_7scenes(tmp_path):
    """make_7scenes(numbers=(0, 1, 2), sub="", K=True) -> folder in 7-Scenes layout."""

    def make(numbers=(0, 1, 2), sub: str = "", K: bool = True, h: int = 24, w: int = 32, ext: str = "png") -> Path:
        root = tmp_path / "seven"
        folder = root / sub if sub else root
        folder.mkdir(parents=True, exist_ok=True)
        for n in numbers:
            rgb, depth = tiny_rgbd(h, w, seed=n)
            write_rgb(folder / f"frame-{n:06d}.color.{ext}", rgb)
            write_gray(folder / f"frame-{n:06d}.depth.png", depth)
            T = np.eye(4)
            T[0, 3] = 0.01 * n
            np.savetxt(folder / f"frame-{n:06d}.pose.txt", T)
        if K:
            np.savetxt(root / "camera-intrinsics.txt", np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]))
        return root

    return make


@pytest.fixture
def make_tum(tmp_path):
    """make_tum(name="rgbd_dataset_freiburg1_tiny") -> TUM layout folder with 3 associable frames,
    one depth image without a colour partner, and a ground truth."""

    def make(name: str = "rgbd_dataset_freiburg1_tiny", h: int = 24, w: int = 32) -> Path:
        root = tmp_path / name
        rgb_lines, depth_lines = ["# color images", "# file", "# timestamp filename"], ["# depth maps"]
        t0 = 1305031102.0
        for k in range(3):
            t_rgb, t_d = t0 + k / 30, t0 + k / 30 + 0.004
            rgb, depth_mm = tiny_rgbd(h, w, seed=k)
            write_rgb(root / "rgb" / f"{t_rgb:.6f}.png", rgb)
            write_gray(root / "depth" / f"{t_d:.6f}.png", (depth_mm.astype(np.uint32) * 5).astype(np.uint16))
            rgb_lines.append(f"{t_rgb:.6f} rgb/{t_rgb:.6f}.png")
            depth_lines.append(f"{t_d:.6f} depth/{t_d:.6f}.png")
        t_lone = t0 + 5.0  # a depth image nothing matches
        write_gray(root / "depth" / f"{t_lone:.6f}.png", np.zeros((h, w), np.uint16))
        depth_lines.append(f"{t_lone:.6f} depth/{t_lone:.6f}.png")
        (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
        (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
        gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
        for k in range(300):  # 100 Hz
            t = t0 - 0.5 + k / 100
            gt.append(f"{t:.4f} {0.1 * k / 100:.4f} 0.0 1.0 0 0 0 1")
        (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
        return root

    return make


@pytest.fixture
def make_graspnet(tmp_path):
    """make_graspnet(n=2, size=(1280, 720), labels=True, complete=False) -> the dataset ROOT holding
    scenes/scene_0003/kinect in the GraspNet-1Billion layout (frames 0..n-1)."""

    def make(n: int = 2, size=(1280, 720), labels: bool = True, complete: bool = False, poses: bool = True) -> Path:
        root = tmp_path / "graspnet"
        cam = root / "scenes" / "scene_0003" / "kinect"
        w, h = size
        for k in range(n):
            rgb = np.zeros((h, w, 3), np.uint8)
            rgb[..., 0] = (np.arange(w) % 256).astype(np.uint8)[None, :]
            depth = np.full((h, w), 700 + k, np.uint16)
            depth[:, :w // 2] = 0
            write_rgb(cam / "rgb" / f"{k:04d}.png", rgb)
            write_gray(cam / "depth" / f"{k:04d}.png", depth)
            if labels:
                lab = np.zeros((h, w), np.uint8)
                lab[h // 4: h // 2, w // 4: w // 2] = 3
                write_gray(cam / "label" / f"{k:04d}.png", lab)
        np.save(cam / "camK.npy", np.array([[631.5, 0, 638.4], [0, 631.2, 366.5], [0, 0, 1]]))
        if poses:
            P = np.tile(np.eye(4), (256, 1, 1))
            P[:, 0, 3] = np.arange(256) * 0.01
            np.save(cam / "camera_poses.npy", P)
        np.save(cam / "cam0_wrt_table.npy", np.eye(4))
        if complete:
            (cam / "COMPLETE").write_text("")
        return root

    return make


def tiny_pretrained_state(scene, size: tuple[int, int]) -> dict:
    """State dict of a tiny `small` network that already finds some objects of `scene` (15 supervised
    steps on every 3rd frame's labels); the starting point of the adaptation tests."""
    import torch

    from adapt.losses import ucn_losses
    from adapt.networks import build_network
    from adapt.preprocess import frames_to_batch

    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 16))
    batch = frames_to_batch(scene.frames[::3], size)
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(15):
        intra, inter = ucn_losses(net(batch["rgb"], batch["xyz"]), batch["labels"], max_pixels=200, generator=gen)
        opt.zero_grad()
        (intra + inter).backward()
        opt.step()
    return net.state_dict()
