"""Quality of the geometric pseudo-labels an adaptation trains on, against the ground truth.

The views are those of the adaptation benchmark (`mvss compare`'s reduced default: 2 adapted + 2
held-out scenes x 64 frames rendered at 320x240, seen at the network's 160x120), every 8th frame;
each view's pseudo-labels are `adapt.mvss.pseudo.geometric_pseudo_labels`, the adaptation's own call.

    OMP_NUM_THREADS=1 python benchmarks/bench_pseudo_labels.py --seeds 0,1,2 --domains target,clutter
    OMP_NUM_THREADS=1 python benchmarks/bench_pseudo_labels.py --seeds 0 -o crease_max=0 -o jump_ratio=0

prints, per domain, seed and split, the mean Overlap F / Boundary F (percent) over the views, and the
worst and mean over all of them. `-o KEY=VALUE` overrides a `GeometricSegmenter` option.
"""
from __future__ import annotations

import argparse

import numpy as np


def label_quality(domain: str, seed: int, every: int, options: dict) -> dict[str, tuple[float, float]]:
    """{split: (Overlap F, Boundary F)} of the geometric pseudo-labels of the benchmark's views."""
    from adapt.checkpoint import DEFAULT_WEIGHTS, load_segmenter
    from adapt.mvss.compare import CompareConfig, render_benchmark
    from adapt.mvss.pseudo_labels import geometric_segments
    from adapt.mvss.views import prepare_views
    from mvss_geo.metrics.segmentation import segmentation_prf

    size = load_segmenter(DEFAULT_WEIGHTS).size
    adapted, heldout = render_benchmark(CompareConfig(seed=seed, domain=domain))
    out = {}
    for split, sequences in (("adapted", adapted), ("heldout", heldout)):
        scores = []
        for si, seq in enumerate(sequences):
            views = prepare_views(seq, si, list(range(0, len(seq), every)), size, seed=0)
            labels = geometric_segments(views, 0, **options)
            scores += [segmentation_prf(v.labels, labels[k]) for k, v in views.items()]
        out[split] = (100 * float(np.mean([s.overlap_f for s in scores])),
                      100 * float(np.mean([s.boundary_f for s in scores])))
    return out


def main() -> None:
    from mvss_geo.command_line import parse_key_values

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2", help="benchmark seeds, comma-separated")
    ap.add_argument("--domains", default="target", help="target and/or clutter, comma-separated")
    ap.add_argument("--every", type=int, default=8, help="score every n-th frame")
    ap.add_argument("-o", dest="options", action="append", default=[], metavar="KEY=VALUE",
                    help="GeometricSegmenter option (repeatable)")
    ap.add_argument("--json", help="also write the table to this JSON file")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    options = parse_key_values(args.options, "-o")
    rows = []
    for domain in args.domains.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            for split, (of, bf) in label_quality(domain, seed, args.every, options).items():
                rows.append({"domain": domain, "seed": seed, "split": split, "overlap_f": of, "boundary_f": bf})
                print(f"{domain:8s} seed {seed} {split:8s} Overlap F {of:5.1f}  Boundary F {bf:5.1f}", flush=True)
    of = [r["overlap_f"] for r in rows]
    print(f"options {options}: Overlap F worst {min(of):.1f}, mean {np.mean(of):.1f} over {len(rows)} splits")
    if args.json:
        from mvss_geo.io_utils import atomic_write_json

        atomic_write_json(args.json, {"options": options, "rows": rows})


if __name__ == "__main__":
    main()
