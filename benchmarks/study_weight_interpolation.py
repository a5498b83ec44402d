"""Would the adapted network forget less if its weights were pulled back toward the pretrained ones?

Reads finished `mvss compare` runs and scores, for every MVSS row, the network whose weights are
pretrained + alpha x (adapted - pretrained) (every floating-point tensor, BatchNorm statistics included;
the adapted row's clustering options), on the run's adapted and held-out scenes, exactly as `mvss
compare` scores its rows (alpha 1 reproduces the row). Prints per run and alpha the Overlap F of both
splits, then the means per domain.

    mvss compare --out runs/cmp_s0 --seed 0 --threads 1 --poses posegraph --gaps 10 --no-ablation \
        --no-paper-row --ate-poses "" --repeats 2
    OMP_NUM_THREADS=1 python benchmarks/study_weight_interpolation.py runs/cmp_s0 runs/cmp_c0 --alphas 0.6,0.8,1
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch


def interpolated(pretrained: dict, adapted: dict, alpha: float) -> dict:
    """pretrained + alpha x (adapted - pretrained) for every floating-point tensor; the others adapted's."""
    return {k: (pretrained[k] + alpha * (v - pretrained[k]) if v.is_floating_point() else v) for k, v in adapted.items()}


def main(argv=None) -> int:
    from adapt.checkpoint import DEFAULT_WEIGHTS, load_segmenter
    from adapt.mvss.compare import CompareConfig, render_benchmark
    from adapt.mvss.evaluate import evaluate_run, summarize

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="output folders of mvss compare")
    p.add_argument("--alphas", default="0.6,0.8,0.9,1.0")
    p.add_argument("--out", help="also write the rows as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    alphas = [float(a) for a in args.alphas.split(",")]
    rows = []
    for run in map(Path, args.runs):
        saved = json.loads((run / "compare_config.json").read_text())
        fields = CompareConfig.__dataclass_fields__
        cfg = CompareConfig(**{k: tuple(v) if isinstance(v, list) and k != "ate_sweep" else v
                               for k, v in saved.items() if k in fields})
        adapted_seqs, held_seqs = render_benchmark(cfg)
        pretrained = load_segmenter(cfg.weights or DEFAULT_WEIGHTS).network.state_dict()
        for ckpt in sorted((run / "runs").glob("mvss-*/checkpoint.pt")):
            seg = load_segmenter(ckpt)
            adapted = {k: v.clone() for k, v in seg.network.state_dict().items()}
            for alpha in alphas:
                seg.network.load_state_dict(interpolated(pretrained, adapted, alpha))
                a = summarize(evaluate_run(seg, adapted_seqs, cfg.eval_every, cfg.eval_max_frames))
                h = summarize(evaluate_run(seg, held_seqs, cfg.eval_every, cfg.eval_max_frames))
                rows.append({"run": str(run), "domain": cfg.domain, "row": ckpt.parent.name, "alpha": alpha,
                             "adapted_overlap_f": a["overlap_f"], "heldout_overlap_f": h["overlap_f"]})
                print(f"{run.name:>12} {ckpt.parent.name:>22} alpha {alpha:.2f}: adapted {a['overlap_f']:5.1f}  "
                      f"held-out {h['overlap_f']:5.1f}", flush=True)
    means = defaultdict(list)
    for r in rows:
        means[(r["domain"], r["alpha"])].append((r["adapted_overlap_f"], r["heldout_overlap_f"]))
    print("\ndomain   alpha  runs  adapted  held-out (mean Overlap F)")
    for (domain, alpha), v in sorted(means.items()):
        m = np.mean(v, axis=0)
        print(f"{domain:>7}  {alpha:5.2f}  {len(v):4d}  {m[0]:7.1f}  {m[1]:8.1f}")
    if args.out:
        from mvss_geo.io_utils import atomic_write_text

        atomic_write_text(args.out, json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
