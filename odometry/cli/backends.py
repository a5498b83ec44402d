"""`odometry backends`: list the pose sources that can be created by name."""
from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--check", action="store_true", help="also try to import each backend")


def run(args: argparse.Namespace) -> int:
    from odometry.registry import available, create

    for name in available():
        line = name
        if args.check:
            try:
                src = create(name)
                doc = (type(src).__doc__ or "").strip().splitlines()
                line = f"{name:10s} ok   {doc[0] if doc else ''}"
            except Exception as exc:  # noqa: BLE001 - reported, not hidden
                line = f"{name:10s} FAIL {type(exc).__name__}: {exc}"
        print(line)
    return 0
