"""GraspNet-1Billion layout (graspnetAPI; REFERENCE.md section 4):

    ROOT/scenes/scene_XXXX/{kinect,realsense}/
        rgb/NNNN.png  depth/NNNN.png (uint16 mm)  label/NNNN.png (0 background, else object id + 1)
        camK.npy (3x3)  camera_poses.npy (N x 4 x 4, camera t expressed in camera 0)
        [cam0_wrt_table.npy]  [COMPLETE (written by our synthetic writer when a scene is finished)]

`gt_poses` are `camera_poses.npy` as stored (T_cam0_cam_t), so frame 0 is the identity and
the "world" is camera 0; `cam0_wrt_table.npy` (when present) is exposed as `T_table_cam0`
and not applied. `eval_crop=True` applies the MVSS evaluation protocol: columns 160:1120 of
the 1280x720 kinect images, resized to 640x480 (colour: area interpolation; depth and
labels: nearest), with K cropped and scaled to match.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional, Union

import numpy as np

from mvss_geo.datasets.base import FileSequence, FrameFiles, pair_by_number, scan_numbered
from mvss_geo.errors import DataError
from mvss_geo.frame import validate_intrinsics
from mvss_geo.geometry import crop_intrinsics, scale_intrinsics
from mvss_geo.resize import resize_nearest, resize_rgbd

log = logging.getLogger(__name__)

CAMERAS = ("kinect", "realsense")
#: MVSS evaluation protocol: crop columns [x0, x1) of a 1280x720 image, then resize to (w, h)
EVAL_CROP_X = (160, 1120)
EVAL_SIZE = (640, 480)
NUM_RX = r"(\d+)\.png"


def resolve_camera_folder(path: Union[str, Path], scene: Optional[int] = None, camera: str = "kinect") -> Path:
    """Camera folder from a camera folder, a scene folder, or the dataset root plus a scene id."""
    path = Path(path)
    if camera not in CAMERAS:
        raise DataError(f"{path}: camera must be one of {CAMERAS}, got {camera!r}")
    if not path.is_dir():
        raise DataError(f"{path}: not a folder")
    if (path / "rgb").is_dir() and (path / "depth").is_dir():
        return path
    if (path / camera).is_dir():
        return path / camera
    if (path / "scenes").is_dir() or path.name == "scenes":
        if scene is None:
            raise DataError(f"{path}: a GraspNet root: pass scene=<id> (e.g. 0 for scenes/scene_0000)")
        scenes = path if path.name == "scenes" else path / "scenes"
        folder = scenes / f"scene_{int(scene):04d}" / camera
        if not folder.is_dir():
            raise DataError(f"{folder}: no such GraspNet scene/camera folder")
        return folder
    raise DataError(f"{path}: not a GraspNet camera folder (rgb/, depth/), scene folder ({'/, '.join(CAMERAS)}/) "
                    f"or root (scenes/)")


class GraspNetSequence(FileSequence):
    """One camera of one GraspNet scene (see the module docstring).

    Args:
        path: camera folder, scene folder, or dataset root (then `scene` is required).
        scene: scene id when `path` is the root.
        camera: "kinect" (default, the MVSS protocol) or "realsense".
        eval_crop: apply the MVSS crop 160:1120 + resize to 640x480 (needs 1280x720 images).
        with_labels: attach label/NNNN.png as `frame.labels` where the file exists.
        fps: timestamps are frame number / fps (GraspNet has no clock; default 1: the frame number).
        K: 3x3 intrinsics of the stored images overriding camK.npy.
        depth_scale: raw depth units per metre (1000).
        fill_depth_gaps: fill one-pixel gaps between agreeing depth samples (True, False, "auto": when
            the sequence's depth is such a lattice; `mvss_geo.depth_gaps`).
    """

    def __init__(self, path, scene: Optional[int] = None, camera: str = "kinect", eval_crop: bool = False,
                 with_labels: bool = True, fps: float = 1.0, K: Optional[np.ndarray] = None,
                 depth_scale: float = 1000.0, fill_depth_gaps: Union[bool, str] = "auto") -> None:
        folder = resolve_camera_folder(path, scene, camera)
        color = scan_numbered(folder / "rgb", NUM_RX)
        depth = scan_numbered(folder / "depth", NUM_RX)
        if not color and not depth:
            raise DataError(f"{folder}: empty GraspNet camera folder (no rgb/NNNN.png, depth/NNNN.png)")
        numbers = pair_by_number(color, depth, folder)
        labels = scan_numbered(folder / "label", NUM_RX) if with_labels else {}
        files = [FrameFiles(name=f"{n:04d}", number=n, color=color[n], depth=depth[n], label=labels.get(n))
                 for n in numbers]

        if K is not None:
            K = validate_intrinsics(K, f"{folder} K option")
        else:
            K = _load_npy(folder / "camK.npy", (3, 3), "intrinsics")
            K = validate_intrinsics(K, str(folder / "camK.npy"))

        gt = None
        pose_file = folder / "camera_poses.npy"
        if pose_file.is_file():
            poses = _load_npy(pose_file, None, "camera poses")
            if poses.ndim != 3 or poses.shape[1:] != (4, 4):
                raise DataError(f"{pose_file}: camera poses must be N x 4 x 4, got {poses.shape}")
            if numbers[-1] >= len(poses):
                raise DataError(f"{pose_file}: {len(poses)} poses but frame {numbers[-1]:04d} exists")
            gt = poses[numbers].astype(np.float64)
        table = folder / "cam0_wrt_table.npy"
        self.T_table_cam0 = _load_npy(table, (4, 4), "table pose") if table.is_file() else None
        #: the synthetic writer marks finished scenes with this file; real GraspNet has none
        self.complete = (folder / "COMPLETE").is_file()

        transform, K_out = None, None
        if eval_crop:
            x0, x1 = EVAL_CROP_X
            w, h = EVAL_SIZE
            K_out = scale_intrinsics(crop_intrinsics(K, x0, 0), w / (x1 - x0), h / 720.0)
            transform = _eval_crop
        if fps <= 0:
            raise DataError(f"{folder}: fps must be > 0, got {fps}")
        scene_name = folder.parent.name
        super().__init__(path=folder, files=files, K=K, timestamps=np.array(numbers, dtype=np.float64) / fps,
                         depth_scale=depth_scale, gt_poses=gt, name=f"{scene_name}/{folder.name}",
                         transform=transform, K_out=K_out, fill_depth_gaps=fill_depth_gaps)
        self.camera = camera
        self.eval_crop = eval_crop


def _eval_crop(rgb, depth, labels, K, files: FrameFiles):
    if rgb.shape[:2] != (720, 1280):
        raise DataError(f"{files.color}: eval_crop needs 1280x720 images, got {rgb.shape[1]}x{rgb.shape[0]}")
    x0, x1 = EVAL_CROP_X
    w, h = EVAL_SIZE
    rgb, depth, K = resize_rgbd(np.ascontiguousarray(rgb[:, x0:x1]), depth[:, x0:x1], crop_intrinsics(K, x0, 0), (w, h))
    if labels is not None:
        labels = resize_nearest(labels[:, x0:x1], (w, h))
    return rgb, np.ascontiguousarray(depth), None if labels is None else np.ascontiguousarray(labels), K


def _load_npy(path: Path, shape, what: str) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: missing {what} file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable {what}: {exc}") from None
    if shape is not None and arr.shape != shape:
        raise DataError(f"{path}: {what} must have shape {shape}, got {arr.shape}")
    return np.asarray(arr, dtype=np.float64)
