"""Shared machinery of the `mvss` and `odometry` commands.

Each subcommand module defines `add_arguments(parser)` and `run(args) -> int`;
heavy imports (torch, open3d) happen inside `run`, so `--help` stays fast.
A module may also define `OUTPUTS = {dest: "file" | "folder"}`: those paths are checked
(`check_output_path`) before `run` starts, so a bad path fails in a line, not after the work.
This is the one place that turns MvssError into an exit code.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from pathlib import Path
from typing import Callable, Iterable, Optional


def make_main(prog: str, description: str, commands: dict[str, tuple[str, str]]) -> Callable[[list[str] | None], int]:
    """Build a `main(argv)` for a command whose subcommands are `name -> (module, one-line help)`."""

    def build_parser() -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog=prog, description=description)
        parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
        sub = parser.add_subparsers(dest="command", metavar="COMMAND")
        for name, (module, help_text) in commands.items():
            p = sub.add_parser(name, help=help_text, description=help_text,
                               formatter_class=argparse.ArgumentDefaultsHelpFormatter)
            p.set_defaults(_module=module)
            importlib.import_module(module).add_arguments(p)
        return parser

    def main(argv: list[str] | None = None) -> int:
        from mvss_geo.errors import MvssError

        parser = build_parser()
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                            format="%(levelname)s %(name)s: %(message)s")
        if not getattr(args, "command", None):
            parser.print_help()
            return 2
        try:
            module = importlib.import_module(args._module)
            check_outputs(args, getattr(module, "OUTPUTS", {}))
            return int(module.run(args) or 0)
        except MvssError as exc:
            print(f"{prog} {args.command}: error: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(f"{prog} {args.command}: interrupted", file=sys.stderr)
            return 130

    return main


def parse_key_values(items: Iterable[str] | None, flag: str = "option") -> dict:
    """["key=value", ...] -> dict; values are JSON where they parse ("3", "true", "[20,10,5]", "{...}"), else text.

    Raises:
        ConfigError: an item without "=" (the message names `flag` and the item).
    """
    import json

    from mvss_geo.errors import ConfigError

    out: dict = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


# ------------------------------------------------------------------ output paths
def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_output_path(path: str | os.PathLike, kind: str, flag: str = "--out") -> Path:
    """Check that `path` can be written as a `kind` ("file" or "folder") before any work starts.

    A file must not be an existing folder, a folder not an existing file; the nearest existing
    folder on the way (the path itself for an existing folder) must be writable; no part of
    the way may be a file.

    Raises:
        ConfigError: one line naming the flag, the path and the problem.
    """
    from mvss_geo.errors import ConfigError

    if kind not in ("file", "folder"):
        raise ValueError(f"kind must be 'file' or 'folder', got {kind!r}")
    path = Path(path)
    if kind == "file" and path.name in ("", ".", ".."):
        raise ConfigError(f"{flag} {str(path)!r}: not a file name")
    if kind == "file" and path.is_dir():
        raise ConfigError(f"{flag} {path}: is a folder; give a file name")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise ConfigError(f"{flag} {path}: is a file, not a folder")
    existing = path if path.is_dir() else path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{flag} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {path}: folder {existing} is not writable")
    return path


def check_outputs(args: argparse.Namespace, outputs: dict) -> None:
    """`check_output_path` for every given `args.<dest>` of `outputs`: {dest: "file" | "folder"}, or
    {dest: (kind, name)} where the message should say `name` (a positional argument) instead of --dest."""
    for dest, spec in outputs.items():
        kind, flag = spec if isinstance(spec, tuple) else (spec, _flag(dest))
        value = getattr(args, dest, None)
        for item in value if isinstance(value, (list, tuple)) else (value,):
            if item is not None and item != "":
                check_output_path(item, kind, flag)


# -------------------------------------------------------------- option types
def _number_type(cast: type, low: float, inclusive: bool = True, what: str = "") -> Callable[[str], float]:
    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value != value or (value < low if inclusive else value <= low):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be {'>=' if inclusive else '>'} {low:g}, got {text}")
        return value

    parse.__name__ = what.replace(" ", "_") or cast.__name__
    return parse


#: argparse `type=` of counts that must be at least 1 (`--every`, `--stride`, `--max-pairs`, ...)
positive_int = _number_type(int, 1, what="an integer >= 1")
#: argparse `type=` of counts that may be 0 (`--start`, `--checkpoint-every`)
nonnegative_int = _number_type(int, 0, what="an integer >= 0")
#: argparse `type=` of quantities that must be > 0 (`--max-diff`)
positive_float = _number_type(float, 0.0, inclusive=False, what="a number > 0")


# -------------------------------------------------------------- pose sources
def pose_source_names() -> list[str]:
    """Every pose source a command can be given by name: "gt" (the sequence's own poses) and each
    backend of the odometry registry (built-in and plugged in through entry points)."""
    from odometry.registry import available

    return ["gt", *available()]


# ---------------------------------------------------------------- intrinsics
INTRINSICS_HELP = ("camera intrinsics as fx,fy,cx,cy (pixels) or a JSON file with fx, fy, cx, cy "
                   "(or x_offset, y_offset), or K (3x3); overrides what the sequence folder holds")


def parse_intrinsics(text: str) -> "np.ndarray":  # noqa: F821 - numpy imported inside
    """`--intrinsics` value -> 3x3 K: "fx,fy,cx,cy", or a JSON file ({"fx","fy","cx","cy"},
    UCN's {"fx","fy","x_offset","y_offset"}, or {"K": 3x3}).

    Raises:
        ConfigError: neither four numbers nor a readable JSON file of that form (the message says which).
    """
    import json

    import numpy as np

    from mvss_geo.errors import ConfigError
    from mvss_geo.frame import validate_intrinsics

    parts = [p for p in text.replace(" ", ",").split(",") if p]
    if len(parts) == 4 and not Path(text).is_file():
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"--intrinsics {text!r}: expected fx,fy,cx,cy (four numbers) or a JSON file") from None
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        where = f"--intrinsics {text}"
    else:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"--intrinsics {text!r}: expected fx,fy,cx,cy (four numbers) or a JSON file; "
                              f"no such file")
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{path}: unreadable intrinsics JSON: {exc}") from None
        try:
            if isinstance(data, dict) and "K" in data:
                K = np.asarray(data["K"], dtype=np.float64).reshape(3, 3)
            else:
                cx = data["cx"] if "cx" in data else data["x_offset"]
                cy = data["cy"] if "cy" in data else data["y_offset"]
                K = np.array([[float(data["fx"]), 0.0, float(cx)], [0.0, float(data["fy"]), float(cy)],
                              [0.0, 0.0, 1.0]])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{path}: intrinsics JSON needs fx, fy, cx, cy (or x_offset, y_offset) or K (3x3); "
                              f"{type(exc).__name__}: {exc}") from None
        where = str(path)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ConfigError(f"{where}: focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
    return validate_intrinsics(K, where)


DEPTH_AS_STORED_HELP = ("read depth as stored: keep one-pixel gaps between depth samples, which are otherwise "
                        "filled when the sequence's depth is such a lattice (registered depth left unfilled)")


def reader_options(intrinsics: Optional[str], depth_as_stored: bool = False) -> dict:
    """Reader options (for `open_sequence`) of the `--intrinsics` and `--depth-as-stored` flags."""
    options: dict = {} if not intrinsics else {"K": parse_intrinsics(intrinsics)}
    if depth_as_stored:
        options["fill_depth_gaps"] = False
    return options


# --------------------------------------------------------------- frame ranges
FRAMES_HELP = "frame range START:STOP[:STEP] of each sequence (Python slice; e.g. 0:100, 50:, ::2); if omitted: all"


def parse_frame_range(text: str, flag: str = "--frames") -> slice:
    """`--frames` value "START:STOP[:STEP]" (or "START") -> slice; empty fields mean "from the start" / "to the end".

    Raises:
        ConfigError: not one to three integers separated by ":", or STEP < 1.
    """
    from mvss_geo.errors import ConfigError

    try:
        parts = [int(x) if x.strip() else None for x in text.split(":")]
    except ValueError:
        parts = []
    if not 1 <= len(parts) <= 3 or (len(parts) == 3 and parts[2] is not None and parts[2] < 1):
        raise ConfigError(f"{flag} {text!r}: expected START:STOP[:STEP] (integers, STEP >= 1)")
    if len(parts) == 1:
        parts = [parts[0], None]
    return slice(*parts)


def select_frames(seq, frames: Optional[str], flag: str = "--frames"):
    """`seq` restricted to the `--frames` range (the sequence itself when `frames` is empty)."""
    from mvss_geo.datasets import SubsetSequence

    if not frames:
        return seq
    return SubsetSequence(seq, range(len(seq))[parse_frame_range(frames, flag)])


def open_sequences(paths, frames: Optional[str], intrinsics: Optional[str] = None,
                   depth_as_stored: bool = False) -> list:
    """The sequences of `paths` (frames START:STOP[:STEP] of each, K of --intrinsics where given)."""
    from mvss_geo.datasets import open_sequence

    options = reader_options(intrinsics, depth_as_stored)
    return [select_frames(open_sequence(p, **options), frames) for p in paths]
