"""Atomic file output: every writer goes to a temporary file in the target's folder, then `os.replace`.

A reader never sees a half-written file, and an interrupted run leaves either the
old file or none (plus, at worst, a stray `.NAME.*.tmp` next to it).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator, Union

import numpy as np

from mvss_geo.errors import DataError

PathLike = Union[str, os.PathLike]


def _default_file_mode() -> int:
    # mkstemp creates 0600 files; give outputs the mode a plain open() would (0666 & ~umask).
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file next to `path` for writing; on clean exit it replaces `path`.

    Parent folders are created. On an exception the temporary file is removed and
    `path` is left untouched.
    """
    if mode not in ("w", "wb", "wt"):
        raise ValueError(f"atomic_open: mode must be 'w', 'wt' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, encoding=encoding if "b" not in mode else None) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the path."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write `text` to `path` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def atomic_write_json(path: PathLike, obj: Any, indent: int = 2) -> Path:
    """Write `obj` as JSON (numpy scalars/arrays and Paths converted) atomically; returns the path."""
    text = json.dumps(obj, indent=indent, default=_json_default, sort_keys=False)
    return atomic_write_text(path, text + "\n")


def atomic_save_npy(path: PathLike, array: np.ndarray) -> Path:
    """`np.save` to `path` atomically (no `.npy` is appended: give the full name); returns the path."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_imwrite(path: PathLike, image: np.ndarray, rgb: bool = True) -> Path:
    """Encode an image by the file extension (png, jpg, ...) with OpenCV and write it atomically.

    Args:
        image: H x W (uint8/uint16) or H x W x 3 / x 4 uint8. Colour images are taken
            as RGB(A) when `rgb` (the convention of RGBDFrame) and converted to BGR for OpenCV.
    Raises:
        DataError: OpenCV cannot encode this image in this format.
    """
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3 and rgb:
        if img.shape[2] == 3:
            img = img[..., ::-1]
        elif img.shape[2] == 4:
            img = img[..., [2, 1, 0, 3]]
    try:
        ok, enc = cv2.imencode(path.suffix or ".png", np.ascontiguousarray(img))
    except cv2.error as exc:
        raise DataError(f"{path}: cannot encode a {img.dtype} image of shape {img.shape} as {path.suffix}: "
                        f"{str(exc).strip().splitlines()[-1]}") from None
    if not ok:
        raise DataError(f"{path}: cannot encode a {img.dtype} image of shape {img.shape} as {path.suffix}")
    return atomic_write_bytes(path, enc.tobytes())
