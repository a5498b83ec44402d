"""Contact sheets: a grid of frames, each shown as RGB | colour-mapped depth | colour-coded labels."""
from __future__ import annotations

import colorsys
from pathlib import Path
from typing import Optional, Sequence, Union

import cv2
import numpy as np

from mvss_geo.errors import DataError
from mvss_geo.frame import RGBDFrame, RGBDSequence


def label_colours(n: int = 256) -> np.ndarray:
    """n x 3 uint8 RGB palette: 0 black, then well-separated hues (golden-ratio steps)."""
    pal = np.zeros((n, 3), dtype=np.uint8)
    for i in range(1, n):
        pal[i] = np.array(colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.55 + 0.45 * (i % 2), 0.95)) * 255
    return pal


def colourise_depth(depth_m: np.ndarray, max_m: Optional[float] = None) -> np.ndarray:
    """H x W depth -> H x W x 3 uint8 RGB (turbo colour map, missing depth black)."""
    valid = depth_m > 0
    hi = max_m or (float(np.percentile(depth_m[valid], 99)) if valid.any() else 1.0)
    lo = float(depth_m[valid].min()) if valid.any() else 0.0
    x = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
    img[~valid] = 0
    return img


def colourise_labels(labels: np.ndarray) -> np.ndarray:
    """H x W int labels (0 background, -1 ignore shown grey) -> H x W x 3 uint8 RGB."""
    pal = label_colours()
    img = pal[np.clip(labels, 0, 255) % 256]
    img[labels < 0] = 128
    return img


def frame_panel(frame: RGBDFrame, caption: str = "", tile_width: int = 320) -> np.ndarray:
    """One row: RGB | depth | labels, each resized to tile_width wide (RGB uint8)."""
    tiles = [frame.rgb, colourise_depth(frame.depth_m)]
    tiles.append(colourise_labels(frame.labels) if frame.labels is not None
                 else np.zeros_like(frame.rgb))
    h = int(round(frame.height * tile_width / frame.width))
    row = np.concatenate([cv2.resize(t, (tile_width, h), interpolation=cv2.INTER_NEAREST) for t in tiles], axis=1)
    if caption:
        (tw, th), base = cv2.getTextSize(caption, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        cv2.rectangle(row, (0, 0), (tw + 8, th + base + 6), (0, 0, 0), -1)
        cv2.putText(row, caption, (4, th + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return row


def contact_sheet(sequences: Sequence[tuple[str, RGBDSequence]], frames_per_sequence: int = 2,
                  tile_width: int = 320, columns: int = 1) -> np.ndarray:
    """Grid image (RGB uint8): for each (caption, sequence), `frames_per_sequence` evenly spaced frames.

    Each frame is a panel RGB | depth | labels; `columns` panels side by side per sheet row.
    """
    rows = []
    for caption, seq in sequences:
        n = len(seq)
        for i in np.unique(np.linspace(0, n - 1, min(frames_per_sequence, n)).round().astype(int)):
            rows.append(frame_panel(seq[int(i)], f"{caption} frame {int(i)}", tile_width))
    if not rows:
        raise DataError("contact sheet: no frames to show")
    h, w = max(r.shape[0] for r in rows), max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, h - r.shape[0]), (0, w - r.shape[1]), (0, 0))) for r in rows]
    rows += [np.zeros_like(rows[0])] * (-len(rows) % columns)
    sheet_rows = [np.concatenate(rows[i:i + columns], axis=1) for i in range(0, len(rows), columns)]
    return np.concatenate(sheet_rows, axis=0)


def open_scenes(path: Union[str, Path], max_scenes: int = 2) -> list[tuple[str, RGBDSequence]]:
    """(caption, sequence) for up to max_scenes scenes of a GraspNet-layout root, or the one sequence at path."""
    from mvss_geo.datasets import open_sequence

    path = Path(path)
    scenes = sorted((path / "scenes").glob("scene_*")) if (path / "scenes").is_dir() else []
    if scenes:
        return [(f"{path.name}/{s.name}", open_sequence(s)) for s in scenes[:max_scenes]]
    return [(path.name, open_sequence(path))]
