"""The self-trained `sfm` network scored the way the adaptation uses it: frame pairs (r, r + gap).

For each held-out synthetic target scene (rendered as benchmarks/bench_sfm_heldout.py does) and each
option set, the source self-trains on the scene, then every pair (r, r + GAP) of it is estimated
(`SfMPoseSource.estimate`, as `mvss adapt --pose sfm` asks it) and compared with the ground truth:
mean translation error (cm) and rotation error (degrees); the tracked ATE (cm, SE(3)-aligned) is given
next to it. Prints a Markdown table of the means and the worst scene; writes OUT/results.json.

    OMP_NUM_THREADS=1 python benchmarks/bench_sfm_pair_gap.py --seeds 0 --steps 400 \\
        --options "self_train_max_gap=4;self_train_max_gap=10" --out runs/bench_sfm_pair_gap
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sfm_heldout import DEFAULT_WEIGHTS, add_scene_arguments, heldout_scenes  # noqa: E402


def pair_errors(source, sequence, gap: int, every: int = 2) -> tuple[float, float]:
    """Mean translation (m) and rotation (rad) error of the estimates of pairs (r, r + gap), r = 0, every, ..."""
    from mvss_geo.geometry import relative_pose

    gt = np.asarray(sequence.gt_poses)
    t_err, r_err = [], []
    for r in range(0, len(sequence) - gap, every):
        E = np.linalg.inv(relative_pose(gt[r], gt[r + gap])) @ source.estimate(sequence[r], sequence[r + gap]).T_b_a
        t_err.append(np.linalg.norm(E[:3, 3]))
        r_err.append(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(np.mean(t_err)), float(np.mean(r_err))


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_scene_arguments(p, seeds="0")
    p.add_argument("--weights", default=DEFAULT_WEIGHTS)
    p.add_argument("--steps", type=int, default=400, help="self_train_steps")
    p.add_argument("--gap", type=int, default=10, help="frame gap of the scored pairs (the adaptation's default)")
    p.add_argument("--options", default="self_train_max_gap=4;self_train_max_gap=10",
                   help="';'-separated option sets, each ','-separated KEY=VALUE of the sfm source")
    p.add_argument("--out", default="runs/bench_sfm_pair_gap")
    args = p.parse_args(argv)

    from mvss_geo.command_line import parse_key_values
    from mvss_geo.datasets import open_sequence
    from mvss_geo.io_utils import atomic_write_json
    from mvss_geo.metrics.trajectory import ate
    from odometry.registry import create

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    labels = [s.strip() for s in args.options.split(";") if s.strip()]
    rows = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        for path in heldout_scenes(out, seed, args.scenes, args.frames, size):
            seq = open_sequence(path)
            for label in labels:
                options = parse_key_values([kv for kv in label.split(",") if kv], "--options")
                src = create("sfm", weights=args.weights, self_train_steps=args.steps, threads=1, **options)
                traj = src.track(seq)
                t_err, r_err = pair_errors(src, seq, args.gap)
                row = {"seed": seed, "scene": path.parent.name, "options": label, "pair_t_cm": 100 * t_err,
                       "pair_r_deg": float(np.degrees(r_err)),
                       "ate_cm": 100 * float(ate(np.asarray(seq.gt_poses), traj.T_world_cam).stats.rmse)}
                rows.append(row)
                print(f"seed {seed} {row['scene']} {label}: pairs {row['pair_t_cm']:.2f} cm {row['pair_r_deg']:.2f} deg, "
                      f"ATE {row['ate_cm']:.2f} cm", flush=True)
    lines = [f"| options | gap-{args.gap} pair t cm (worst) | pair r deg (worst) | ATE cm (worst) |", "|---|---|---|---|"]
    for label in labels:
        v = [r for r in rows if r["options"] == label]
        cells = [f"{np.mean([r[k] for r in v]):.2f} ({max(r[k] for r in v):.2f})" for k in ("pair_t_cm", "pair_r_deg", "ate_cm")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    atomic_write_json(out / "results.json", {"command": vars(args), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
