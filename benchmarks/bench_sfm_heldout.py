"""The learned pose source against the baselines on held-out synthetic target scenes of several seeds.

For each seed, renders (once, into OUT/SYN_<seed>) the held-out target scenes 100, 101, ... the way
docs/sfm.md does (`mvss synth --domain target --split heldout --frames 96 --width 320 --height 240`),
runs every backend on every scene (as `odometry compare` does: same pipeline, same ATE) and prints a
Markdown table: ATE RMSE per scene, the mean and median per backend, and each backend's ratio to
constant velocity. Writes OUT/results.json (atomically) and OUT/table.md.

    OMP_NUM_THREADS=1 python benchmarks/bench_sfm_heldout.py --seeds 0,1,2 --out runs/bench_sfm_heldout
    # backends: --backends "sfm(weights=W;threads=1;keyframe_stride=1;self_train_steps=400),constvel,identity"

Each self-trained `sfm` backend trains for minutes per scene (800 steps: ~3 min on one core); the
default specs are the recommended 800 self-training steps and the cheaper 400 (docs/sfm.md).
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

DEFAULT_WEIGHTS = "adapt/weights/pose_synth_target.pt"
DEFAULT_BACKENDS = (f"sfm(weights={DEFAULT_WEIGHTS};threads=1;keyframe_stride=1;self_train_steps=800),"
                    f"sfm(weights={DEFAULT_WEIGHTS};threads=1;keyframe_stride=1;self_train_steps=400),"
                    "constvel,identity")


def heldout_scenes(out: Path, seed: int, scenes: int, frames: int, size: tuple[int, int]) -> list[Path]:
    """Render (where absent) and list the held-out target scenes of `seed` under OUT/SYN_<seed>."""
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    root = out / f"SYN_{seed}"
    ids = write_dataset(root, SynthConfig.for_domain("target"), scenes, frames=frames, seed=seed, split="heldout",
                        size=size)
    return [root / "scenes" / f"scene_{i:04d}" / "kinect" for i in ids]


def add_scene_arguments(p: argparse.ArgumentParser, seeds: str) -> None:
    """--seeds, --scenes, --frames, --size: which held-out scenes `heldout_scenes` renders."""
    p.add_argument("--seeds", default=seeds, help="comma-separated generator seeds")
    p.add_argument("--scenes", type=int, default=4, help="held-out scenes per seed (ids 100, 101, ...)")
    p.add_argument("--frames", type=int, default=96)
    p.add_argument("--size", default="320x240", help="render size WxH")


def summarise(rows: Sequence[dict], labels: Sequence[str], reference: Optional[str] = "constvel") -> str:
    """Markdown: one line per scene (ATE cm per backend), then mean, median and the ratio to `reference`."""
    head = "| seed / scene | " + " | ".join(labels) + " |"
    lines = [head, "|" + "---|" * (len(labels) + 1)]
    for r in rows:
        cells = [f"{r['ate_cm'][lab]:.2f}" if lab in r["ate_cm"] else "failed" for lab in labels]
        lines.append(f"| {r['seed']} / {r['scene']} | " + " | ".join(cells) + " |")
    table = {lab: np.array([r["ate_cm"].get(lab, np.nan) for r in rows]) for lab in labels}
    lines.append("| mean | " + " | ".join(f"{np.nanmean(v):.2f}" for v in table.values()) + " |")
    lines.append("| median | " + " | ".join(f"{np.nanmedian(v):.2f}" for v in table.values()) + " |")
    if reference in table:
        ref = table[reference]
        ratio = [f"{np.nanmean(ref) / np.nanmean(v):.1f}x mean, {int(np.sum(ref >= 2 * v))}/{len(v)} scenes >= 2x"
                 for v in table.values()]
        lines.append(f"| {reference} / backend | " + " | ".join(ratio) + " |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_scene_arguments(p, seeds="0,1,2")
    p.add_argument("--backends", default=DEFAULT_BACKENDS, help="backend specs as `odometry compare --backends`")
    p.add_argument("--out", default="runs/bench_sfm_heldout", help="output folder (scenes, results.json, table.md)")
    args = p.parse_args(argv)

    from mvss_geo.datasets import open_sequence
    from mvss_geo.io_utils import atomic_write_json, atomic_write_text
    from odometry.pipeline import compare_backends, parse_backend_specs

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    specs = parse_backend_specs(args.backends)
    labels = [label for label, _, _ in specs]
    rows = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        for path in heldout_scenes(out, seed, args.scenes, args.frames, size):
            results = compare_backends(open_sequence(path), specs)
            row = {"seed": seed, "scene": path.parent.name, "ate_cm": {}, "errors": {}}
            for r in results:
                if "ate_rmse_m" in r:
                    row["ate_cm"][r["label"]] = 100 * r["ate_rmse_m"]
                else:
                    row["errors"][r["label"]] = r.get("error", "no ground truth")
            rows.append(row)
            print(f"seed {seed} {path.parent.name}: " + ", ".join(f"{k} {v:.2f} cm" for k, v in row["ate_cm"].items()),
                  flush=True)
    table = summarise(rows, labels)
    print(table)
    atomic_write_json(out / "results.json", {"command": vars(args), "rows": rows})
    atomic_write_text(out / "table.md", "# Learned pose on held-out synthetic scenes\n\nATE RMSE (cm, SE(3)-aligned).\n\n"
                      + table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
