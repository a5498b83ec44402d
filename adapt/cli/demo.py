"""`mvss demo`: render a small synthetic target scene, track it, adapt the shipped network on it, report."""
from __future__ import annotations

import argparse

OUTPUTS = {"out": "folder"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="mvss-demo", help="output folder (overlays, run log, adapted checkpoint)")
    p.add_argument("--frames", type=int, default=96, help="frames of the scene")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=(320, 240), help="render resolution")
    p.add_argument("--scene", type=int, default=100, help="target scene id (100.. are the held-out ids)")
    p.add_argument("--pose", default="posegraph", help="pose source; if omitted: the geometric posegraph")
    p.add_argument("--gap", type=int, default=10)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--weights", default=None, help="checkpoint to adapt; if omitted: the shipped pretrained one")
    p.add_argument("--tiny", action="store_true", help="a seconds-long smoke run (12 frames at 80x60, gap 4)")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.mvss.demo import run_demo

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.tiny:
        args.frames, args.size, args.gap = 12, (80, 60), 4
    res = run_demo(out_dir=args.out, frames=args.frames, size=tuple(args.size), scene=args.scene, pose=args.pose,
                   gap=args.gap, lr=args.lr, weights=args.weights, progress=not args.no_progress,
                   print_fn=lambda s: print(s, flush=True))
    b, a = res["before"], res["after"]
    ate = res.get("ate_m")
    print()
    print(f"pose source {args.pose}: ATE {'n/a' if ate is None else f'{100 * ate:.2f} cm'} over {args.frames} frames")
    print(f"{'':14}{'Overlap F':>10}{'Boundary F':>12}")
    print(f"{'pretrained':14}{b['overlap_f']:>10.1f}{b['boundary_f']:>12.1f}")
    print(f"{'adapted':14}{a['overlap_f']:>10.1f}{a['boundary_f']:>12.1f}")
    print(f"{'change':14}{a['overlap_f'] - b['overlap_f']:>+10.1f}{a['boundary_f'] - b['boundary_f']:>+12.1f}")
    sup = res.get("supervised")
    if sup:
        print(f"{'supervised':14}{sup['overlap_f']:>10.1f}{sup['boundary_f']:>12.1f}   (trained with target labels)")
        gaps = [(sup[k] - b[k], a[k] - b[k]) for k in ("overlap_f", "boundary_f")]
        print("gap to the supervised network recovered: "
              + ", ".join(f"{name} {100 * got / gap:.0f} %" if gap > 0 else f"{name} n/a"
                          for name, (gap, got) in zip(("Overlap F", "Boundary F"), gaps)))
    print(f"{res['run']['pairs_per_second']:.2f} pairs/s, {res['seconds']:.0f} s in all; overlays in {res['overlays_dir']}")
    return 0
