"""Run manifests: an output folder (or file) records which inputs and options made it.

A run writes `run.json` into its output folder before any work (status "running"), and
"finished" or "failed" (with the error) when it ends. A later run into the same place goes on
only when its command, inputs and options are those of the manifest; otherwise it stops with
one line naming what differs, and changes nothing. `overwrite=True` clears a folder the tool
recognises as its own (it holds a manifest) and starts over; a non-empty folder without a
manifest is never written into, with or without `overwrite`, since it may hold anything.

A run whose output is one file (`odometry run --out traj.txt`) keeps its manifest next to it
(`traj.txt.run.json`).

Inputs are identified by content, not by path: a weights file by the SHA-256 of its bytes, a
sequence by `sequence_fingerprint` (frame file names and sizes, the bytes of a sample of frames,
and the intrinsics, timestamps and reference poses the reader produced). Paths are recorded for
the reader of the manifest and are not compared, so a moved or copied dataset resumes.
"""
from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.io_utils import atomic_write_json

PathLike = Union[str, os.PathLike]

MANIFEST_NAME = "run.json"
FILE_MANIFEST_SUFFIX = ".run.json"
TOOL = "mvss-geo"
FORMAT = 1
#: frames whose files are hashed byte for byte in a sequence fingerprint (first, last, evenly between)
SAMPLED_FRAMES = 8
#: keys recorded for the reader of a manifest and never compared
INFORMATIONAL_KEYS = frozenset({"path", "name"})


class RunFolderError(ConfigError):
    """An output folder holds another run, or something that is not a run of this tool."""


# --------------------------------------------------------------- fingerprints
def file_digest(path: PathLike, chunk: int = 1 << 20) -> str:
    """SHA-256 (hex) of a file's bytes.

    Raises:
        DataError: the file is missing or unreadable.
    """
    path = Path(path)
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(chunk), b""):
                h.update(block)
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return h.hexdigest()


def file_input(path: PathLike) -> dict:
    """Manifest entry of an input file: its path (informational) and SHA-256."""
    return {"path": str(path), "sha256": file_digest(path)}


def _frame_files(seq) -> Optional[list]:
    """The FrameFiles of the frames of `seq` in order (through subsets), or None for in-memory data."""
    files = getattr(seq, "files", None)
    if files is not None:
        return list(files)
    base, indices = getattr(seq, "base", None), getattr(seq, "indices", None)
    if base is not None and indices is not None:
        inner = _frame_files(base)
        return None if inner is None else [inner[i] for i in indices]
    return None


def _array_bytes(a: Any) -> bytes:
    return b"none" if a is None else np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes()


def sequence_fingerprint(seq) -> dict:
    """Content fingerprint of an opened RGB-D sequence (whatever frames it selects).

    Hashed: every frame's file names (relative to the sequence folder) and sizes; the bytes of
    the files of SAMPLED_FRAMES frames (first, last and evenly spaced between); the frame names,
    intrinsics, timestamps, depth scale and reference poses as read. Cheap (one stat per file,
    a few images read) and independent of where the data lies and of file times, which copies
    change. Not detected: an edit of an unsampled image that keeps its size.

    Returns:
        {"path", "name", "frames", "fingerprint"} (a 16-hex-digit digest).
    Raises:
        DataError: a frame file is missing or unreadable.
    """
    h = hashlib.sha256()
    n = len(seq)
    h.update(f"frames {n}\n".encode())
    h.update("\n".join(seq.frame_names).encode())
    for a in (seq.K, seq.timestamps, seq.gt_poses):
        h.update(_array_bytes(a))
    scale = getattr(seq, "depth_scale", None) or getattr(getattr(seq, "base", None), "depth_scale", None)
    h.update(f"depth_scale {scale}\n".encode())
    files = _frame_files(seq)
    if files:
        root = Path(seq.path)
        sampled = set(np.unique(np.linspace(0, n - 1, min(n, SAMPLED_FRAMES)).round().astype(int)).tolist())
        for i, f in enumerate(files):
            for p in (f.color, f.depth, f.label):
                if p is None:
                    continue
                try:
                    size = os.stat(p).st_size
                except OSError as exc:
                    raise DataError(f"{p}: cannot read: {exc.strerror or exc}") from None
                try:
                    rel = os.path.relpath(p, root)
                except ValueError:  # another drive (Windows)
                    rel = Path(p).name
                h.update(f"{rel} {size}\n".encode())
                if i in sampled:
                    h.update(bytes.fromhex(file_digest(p)))
    return {"path": str(seq.path), "name": seq.name, "frames": n, "fingerprint": h.hexdigest()[:16]}


# ------------------------------------------------------------------- compare
def _normalise(obj: Any) -> Any:
    """JSON round trip: tuples become lists, numpy scalars numbers, as a stored manifest reads back."""
    from mvss_geo.io_utils import _json_default

    return json.loads(json.dumps(obj, default=_json_default))


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            if k in INFORMATIONAL_KEYS:
                continue
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out or {prefix: {}}
    if isinstance(obj, list) and any(isinstance(v, dict) for v in obj):
        out = {f"{prefix}.count": len(obj)}
        for i, v in enumerate(obj):
            out.update(_flatten(v, f"{prefix}.{i}"))
        return out
    return {prefix: obj}


def _short(v: Any, width: int = 40) -> str:
    text = "unset" if v is _MISSING else json.dumps(v)
    return text if len(text) <= width else text[:width - 3] + "..."


_MISSING = object()


def _describe(key: str, old: Any, new: Any, old_rec: dict, new_rec: dict) -> str:
    """One difference as a phrase; a sequence's content names the two folders."""
    parts = key.split(".")
    if parts[-1] in ("fingerprint", "sha256") and len(parts) >= 2:
        def where(rec):
            node: Any = rec
            for p in parts[:-1]:
                node = node[int(p)] if isinstance(node, list) else node.get(p, {})
                if node is None:
                    return "?"
            return node.get("path", "?") if isinstance(node, dict) else "?"

        with contextlib.suppress(Exception):
            label = ".".join(parts[1:-1] if parts[0] == "inputs" else parts[:-1])
            then, now = where(old_rec), where(new_rec)
            if then == now:
                return f"{label} content ({now}: other frames or changed files)"
            return f"{label} content (run: {then}, now: {now})"
    if parts[0] == "inputs":
        key = ".".join(parts[1:])
    return f"{key} (run: {_short(old)}, now: {_short(new)})"


def differences(stored: dict, wanted: dict) -> list[str]:
    """What differs between two manifests' command, inputs and options, as phrases (empty: the same run)."""
    old = _flatten({k: stored.get(k) for k in ("command", "inputs", "options")})
    new = _flatten({k: wanted.get(k) for k in ("command", "inputs", "options")})
    diffs = []
    for key in list(old) + [k for k in new if k not in old]:
        a, b = old.get(key, _MISSING), new.get(key, _MISSING)
        if a != b:
            diffs.append(_describe(key, a, b, stored, wanted))
    return diffs


# --------------------------------------------------------------- run folder
@dataclass
class RunRecord:
    """A run's manifest and where it lives; `finish` / `fail` record how the run ended.

    Used as a context manager, an exception marks the run "failed" (with the error) and a clean
    exit marks it "finished" unless `finish` or `fail` was called.
    """

    manifest_path: Path
    record: dict
    resumed: bool = False
    #: only "finished" is written (an output being replaced keeps its own manifest until then)
    deferred: bool = False
    _ended: bool = field(default=False, repr=False)

    @property
    def status(self) -> str:
        return self.record["status"]

    def _write(self, status: str, **extra) -> None:
        self.record.update(status=status, updated=_now(), **extra)
        if status == "finished" or not self.deferred:
            atomic_write_json(self.manifest_path, self.record)

    def finish(self, **results) -> None:
        """Mark the run finished; `results` (small, JSON-ready) are stored under "results"."""
        self._ended = True
        self._write("finished", **({"results": _normalise(results)} if results else {}))

    def fail(self, reason: str) -> None:
        """Mark the run failed with a one-line reason."""
        self._ended = True
        self._write("failed", error=" ".join(str(reason).split())[:500])

    def __enter__(self) -> "RunRecord":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._ended:
            return False
        if exc_type is None:
            self.finish()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.fail("interrupted")
        else:
            self.fail(f"{exc_type.__name__}: {exc}")
        return False


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def read_manifest(path: PathLike) -> Optional[dict]:
    """The manifest at `path` if it is one of this tool's, else None."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("tool") == TOOL else None


def _new_record(command: str, inputs: dict, options: dict, info: Optional[dict]) -> dict:
    rec = {"tool": TOOL, "format": FORMAT, "command": command, "status": "running", "created": _now(),
           "inputs": _normalise(inputs), "options": _normalise(options)}
    if info:
        rec["info"] = _normalise(info)
    return rec


def _refuse(where: Path, stored: dict, diffs: list[str], flag: str) -> RunFolderError:
    what = stored.get("command", "another command")
    return RunFolderError(
        f"{where} holds the output of `{what}` with other inputs or options: {'; '.join(diffs)}. Nothing was changed; "
        f"rerun with --overwrite to replace it, or choose another {flag}")


def prepare_run_dir(out: PathLike, command: str, inputs: dict, options: dict, overwrite: bool = False,
                    info: Optional[dict] = None, flag: str = "--out") -> RunRecord:
    """Claim output folder `out` for a run; call before any work.

    - new or empty folder: created, manifest written ("running");
    - a run folder of the same command, inputs and options: the manifest says "running" again
      (`resumed` is True) and the caller goes on where the folder stands;
    - a run folder of anything else: RunFolderError naming the differences, nothing touched,
      unless `overwrite`, which empties the folder first;
    - a non-empty folder without a manifest: RunFolderError, with or without `overwrite`;
    - a folder holding only a manifest (a run that stopped before writing anything): taken over.

    Args:
        inputs: what the run reads, by content (`sequence_fingerprint`, `file_input`, frame ranges).
        options: the settings that change the result (JSON-ready).
        info: recorded, not compared (settings that do not change the result).
    Raises:
        RunFolderError: see above; ConfigError: `out` is a file.
    """
    out = Path(out)
    manifest_path = out / MANIFEST_NAME
    wanted = _new_record(command, inputs, options, info)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{flag} {out}: is a file, not a folder")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if entries == [MANIFEST_NAME] and read_manifest(manifest_path) is not None:
        entries = []  # a run that stopped before writing anything (e.g. on a mistyped option): nothing to keep
    resumed = False
    if entries:
        stored = read_manifest(manifest_path)
        if stored is None:
            raise RunFolderError(
                f"{flag} {out}: the folder is not empty and holds no {MANIFEST_NAME} of this tool, so it is not a "
                f"run folder and nothing in it is changed (not even with --overwrite); choose a new or empty folder")
        diffs = differences(stored, wanted)
        if overwrite:
            clear_folder(out)
        elif diffs:
            raise _refuse(out, stored, diffs, flag)
        else:
            resumed = True
            wanted["created"] = stored.get("created", wanted["created"])
            wanted["runs"] = int(stored.get("runs", 1)) + 1
    out.mkdir(parents=True, exist_ok=True)
    rec = RunRecord(manifest_path, wanted, resumed)
    rec._write("running")
    return rec


def clear_folder(folder: Path) -> None:
    """Remove everything inside `folder` (the folder stays). Only for folders holding a manifest."""
    if read_manifest(folder / MANIFEST_NAME) is None:
        raise RunFolderError(f"{folder}: not a run folder of this tool (no {MANIFEST_NAME}); not cleared")
    for p in folder.iterdir():
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def prepare_run_file(out: PathLike, command: str, inputs: dict, options: dict, overwrite: bool = False,
                     info: Optional[dict] = None, flag: str = "--out") -> RunRecord:
    """As `prepare_run_dir` for a run whose output is the one file `out`; the manifest is OUT.run.json.

    An existing `out` without a manifest of this tool (a file of anything, e.g. a reference
    trajectory) is replaced only with `overwrite`. A file being replaced keeps its manifest until
    the run finishes (the caller writes `out` atomically just before `finish`): a run that fails
    leaves the earlier file and its manifest as they were.
    """
    out = Path(out)
    manifest_path = out.with_name(out.name + FILE_MANIFEST_SUFFIX)
    wanted = _new_record(command, inputs, options, info)
    if out.is_dir():
        raise ConfigError(f"{flag} {out}: is a folder; give a file name")
    resumed = False
    if out.exists():
        stored = read_manifest(manifest_path)
        if stored is None and not overwrite:
            raise RunFolderError(
                f"{flag} {out}: the file exists and was not written by a run of this tool (no {manifest_path.name}); "
                f"nothing was changed; rerun with --overwrite to replace it, or choose another {flag}")
        diffs = differences(stored, wanted) if stored is not None else ["no manifest"]
        if diffs and overwrite:
            rec = RunRecord(manifest_path, wanted, deferred=True)
            rec._write("running")
            return rec
        if diffs:
            raise _refuse(out, stored, diffs, flag)
        else:
            resumed = True
            wanted["created"] = stored.get("created", wanted["created"])
            wanted["runs"] = int(stored.get("runs", 1)) + 1
    rec = RunRecord(manifest_path, wanted, resumed)
    rec._write("running")
    return rec
