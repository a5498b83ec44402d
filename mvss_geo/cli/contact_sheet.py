"""`mvss contact-sheet`: a PNG grid of a few frames (RGB, depth colour-mapped, labels colour-coded)."""
from __future__ import annotations

import argparse

OUTPUTS = {"out": "file"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", metavar="DIR", help="dataset roots (scenes/...) or sequence folders")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--scenes", type=int, default=2, help="scenes per dataset root")
    p.add_argument("--frames", type=int, default=2, help="frames per scene")
    p.add_argument("--tile-width", type=int, default=320)
    p.add_argument("--columns", type=int, default=1, help="frame panels (RGB | depth | labels) per sheet row")


def run(args: argparse.Namespace) -> int:
    from mvss_geo.io_utils import atomic_imwrite
    from mvss_geo.synth.preview import contact_sheet, open_scenes

    seqs = [s for p in args.paths for s in open_scenes(p, args.scenes)]
    sheet = contact_sheet(seqs, args.frames, args.tile_width, args.columns)
    atomic_imwrite(args.out, sheet)
    print(f"{args.out}: {len(seqs)} sequences x {args.frames} frames, {sheet.shape[1]}x{sheet.shape[0]}")
    return 0
