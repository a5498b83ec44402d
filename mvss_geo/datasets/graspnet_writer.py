"""Write synthetic scenes in the GraspNet-1Billion layout (REFERENCE.md section 4), resumably.

    ROOT/splits.json                      split name -> scene ids, seed, config digest, size
    ROOT/synth_config.json                the effective SynthConfig
    ROOT/scenes/scene_%04d/kinect/
        rgb/%04d.png  depth/%04d.png (uint16 mm)  label/%04d.png (0 background, 1..N objects)
        camK.npy  camera_poses.npy (N x 4 x 4: inv(T_world_cam0) @ T_world_camt)
        cam0_wrt_table.npy (T_world_cam0, world = table frame)  synth.json (scene seed, config, and per
        object its label, family and placement)  COMPLETE (written last)

A scene with COMPLETE is skipped; one without is removed and rendered again. Every file
is written atomically (mvss_geo.io_utils). Scene ids: split "adapt" (target, clutter) and "train"
(pretrain) use 0, 1, ...; "heldout" (target, clutter) uses 100, 101, ... (as GraspNet's test
scenes follow its 100 training scenes), so the splits are disjoint by construction.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Callable, Optional, Union

import cv2
import numpy as np

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.geometry import se3_inv
from mvss_geo.io_utils import atomic_save_npy, atomic_write_json
from mvss_geo.synth.config import SynthConfig
from mvss_geo.synth.png import encode_png
from mvss_geo.synth.renderer import Render, render_scene_iter
from mvss_geo.synth.scene import sample_scene

log = logging.getLogger(__name__)

#: split -> first scene id, per domain
SPLITS = {"target": {"adapt": 0, "heldout": 100}, "clutter": {"adapt": 0, "heldout": 100}, "pretrain": {"train": 0}}
PNG_LEVEL = 1
CAMERA = "kinect"
#: bumped when the same seed and config render different images; recorded with every scene
GENERATOR_VERSION = 7


def scene_seed(seed: int, domain: str, scene_id: int) -> int:
    """Seed of scene `scene_id` of a dataset generated with `seed` (distinct per domain)."""
    code = {"pretrain": 1, "target": 2, "clutter": 3}[domain]
    return int(np.random.SeedSequence([int(seed), code, int(scene_id)]).generate_state(1)[0])


def split_scene_ids(domain: str, split: str, n: int) -> list[int]:
    """The first n scene ids of `split` ("all": every split of the domain, n each)."""
    splits = SPLITS[domain]
    names = list(splits) if split == "all" else [split]
    ids: list[int] = []
    for name in names:
        if name not in splits:
            raise ConfigError(f"split {name!r} does not exist for domain {domain!r}; splits: {list(splits)} or 'all'")
        if name == "adapt" and n > 100:
            raise ConfigError(f"split 'adapt' holds at most 100 scenes (ids 0-99), asked for {n}")
        ids += [splits[name] + i for i in range(n)]
    return ids


def split_of(domain: str, scene_id: int) -> str:
    if domain == "pretrain":
        return "train"
    return "heldout" if scene_id >= 100 else "adapt"


def _write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary name, then rename (atomic against interruption; no fsync per frame:
    the scene's COMPLETE marker is written after an os.sync, see write_scene)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def _png(path: Path, image: np.ndarray, level: int, kind: str) -> None:
    """PNG of `image` (colour in RGB order) at zlib `level`.

    Level 1 (the default): `mvss_geo.synth.png.encode_png`. Colour and depth are Sub-filtered and,
    when they carry sensor noise (which string matching cannot exploit), Huffman-coded by the
    vectorised encoder there (1.7-2x faster than libpng + zlib level 1; colour the same size,
    depth 6 % larger); flat images (noise-free renders) and labels use zlib level 1 with run-length matching
    (labels Up-filtered). Level 0: stored, no filters (fastest, about 2x larger). Other levels:
    libpng + zlib at that level.
    """
    if level == 1:
        data = encode_png(image, "rle" if kind == "label" else "auto", "up" if kind == "label" else "sub")
    else:
        params = [cv2.IMWRITE_PNG_COMPRESSION, level]
        if level == 0:  # stored: skip the row filters too, they only help compression
            params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, enc = cv2.imencode(".png", image, params)
        if not ok:
            raise DataError(f"{path}: cannot encode {image.dtype} image of shape {image.shape}")
        data = enc.data
    _write_bytes(path, data)


def write_frame(folder: Path, index: int, render: Render, png_level: int = PNG_LEVEL) -> None:
    """rgb/, depth/ (uint16 mm, 0 = missing) and label/ (uint8, or uint16 above 255 objects) PNGs of one frame.

    png_level: 1 (default, see _png), 0 = stored (fastest, about 2x larger), or a zlib level for
    rgb and depth; labels always use level 1.
    """
    name = f"{index:04d}.png"
    for sub in ("rgb", "depth", "label"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    _png(folder / "rgb" / name, render.rgb, png_level, "rgb")
    depth_mm = np.rint(render.depth_m * np.float32(1000.0))
    np.clip(depth_mm, 0, 65535, out=depth_mm)
    # big-endian (PNG's byte order) straight from the float image when encode_png writes it
    _png(folder / "depth" / name, depth_mm.astype(">u2" if png_level == 1 else np.uint16), png_level, "depth")
    labels = render.labels
    _png(folder / "label" / name, labels.astype(np.uint8 if labels.max() < 256 else np.uint16), 1, "label")


def scene_folder(root: Union[str, Path], scene_id: int) -> Path:
    return Path(root) / "scenes" / f"scene_{int(scene_id):04d}" / CAMERA


def write_scene(root: Union[str, Path], scene_id: int, config: SynthConfig, seed: int, frames: int = 256,
                size: tuple[int, int] = (640, 480), progress: Optional[Callable[[int], None]] = None,
                png_level: int = PNG_LEVEL) -> bool:
    """Render scene `scene_id` of the dataset `seed` into ROOT and mark it COMPLETE.

    Returns False when the scene was already complete (with the same config, seed, frames
    and size; different ones raise ConfigError), True when it was (re)rendered.
    `progress(n)` is called after each written frame.
    """
    folder = scene_folder(root, scene_id)
    s_seed = scene_seed(seed, config.domain, scene_id)
    meta = {"scene_id": int(scene_id), "scene_seed": s_seed, "seed": int(seed), "domain": config.domain,
            "split": split_of(config.domain, scene_id), "frames": int(frames), "width": int(size[0]),
            "height": int(size[1]), "config_digest": config.digest(), "generator": GENERATOR_VERSION}
    complete = folder / "COMPLETE"
    if complete.is_file():
        try:
            done = json.loads(complete.read_text())
        except ValueError:
            done = None
        if done == meta:
            log.debug("%s: complete, skipped", folder)
            return False
        if done is not None:
            diff = {k: (done.get(k), v) for k, v in meta.items() if done.get(k) != v}
            raise ConfigError(f"{folder}: already complete with other settings {diff} (stored, asked); "
                              f"use another --out or remove the scene")
    if folder.exists():
        log.info("%s: incomplete scene, rendering it again", folder)
        shutil.rmtree(folder)
    poses = []
    K = None
    scene = sample_scene(config, s_seed)
    for i, r in enumerate(render_scene_iter(config, s_seed, frames, size, scene=scene)):
        write_frame(folder, i, r, png_level)
        poses.append(r.T_world_cam)
        K = r.K
        if progress is not None:
            progress(1)
    poses_w = np.stack(poses)
    atomic_save_npy(folder / "camK.npy", K)
    atomic_save_npy(folder / "camera_poses.npy", se3_inv(poses_w[0]) @ poses_w)
    atomic_save_npy(folder / "cam0_wrt_table.npy", poses_w[0])
    objects = [{"label": o.instance, "family": o.family, "placement": o.placement} for o in scene.objects]
    atomic_write_json(folder / "synth.json", {**meta, "config": config.to_dict(), "objects": objects})
    os.sync()  # the frames are on disk before the marker that says so
    atomic_write_json(complete, meta)
    return True


def read_splits(root: Union[str, Path]) -> dict:
    """Contents of ROOT/splits.json ({} when absent)."""
    path = Path(root) / "splits.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise DataError(f"{path}: unreadable splits file: {exc}") from None


def _record_splits(root: Path, config: SynthConfig, seed: int, frames: int, size: tuple[int, int],
                   scene_ids: list[int]) -> dict:
    """Merge scene_ids into ROOT/splits.json; a root holds one domain, seed, config and size only."""
    head = {"domain": config.domain, "seed": int(seed), "config_digest": config.digest(), "frames": int(frames),
            "width": int(size[0]), "height": int(size[1]), "generator": GENERATOR_VERSION}
    old = read_splits(root)
    if old:
        diff = {k: (old.get(k), v) for k, v in head.items() if old.get(k) != v}
        if diff:
            raise ConfigError(f"{root / 'splits.json'}: this root was generated with other settings {diff} "
                              f"(stored, asked); use another --out")
    splits: dict[str, list[int]] = {k: list(v) for k, v in old.get("splits", {}).items()}
    for sid in scene_ids:
        ids = splits.setdefault(split_of(config.domain, sid), [])
        if sid not in ids:
            ids.append(sid)
    out = {**head, "splits": {k: sorted(v) for k, v in splits.items()}}
    atomic_write_json(root / "splits.json", out)
    atomic_write_json(root / "synth_config.json", config.to_dict())
    return out


def write_dataset(root: Union[str, Path], config: SynthConfig, scenes: int, frames: int = 256, seed: int = 0,
                  split: str = "all", size: tuple[int, int] = (640, 480),
                  progress: Optional[Callable[[int], None]] = None, png_level: int = PNG_LEVEL) -> list[int]:
    """Write `scenes` scenes of `split` (each split with "all") into ROOT; returns the scene ids.

    Resumable and idempotent: complete scenes are skipped, half-written ones redone.
    """
    root = Path(root)
    ids = split_scene_ids(config.domain, split, scenes)
    _record_splits(root, config, seed, frames, size, ids)
    for sid in ids:
        if not write_scene(root, sid, config, seed, frames, size, progress, png_level) and progress is not None:
            progress(frames)
    return ids
