"""Where a segmenter's Overlap F goes on the adaptation benchmark: split objects or false objects.

For the views of `mvss compare`'s reduced benchmark (2 adapted + 2 held-out scenes x 64 frames at 320x240,
every 4th frame), prints per split the Overlap F of the network's clusters as they are, and with two
oracle repairs that use the ground truth (a diagnostic, never a result):
- merge: the clusters whose pixels mostly lie on the same object are merged into one (no split object);
- drop: the clusters mostly on the background are removed (no false object);
- both.
and the counts behind them: objects split (two or more clusters with over 10 % of the object each) and
false clusters (over half on the background). `--source geometric` studies the adaptation's geometric
pseudo-labels of the same views instead (at the network's input size, as the adaptation sees them).

    OMP_NUM_THREADS=1 python benchmarks/study_error_modes.py --weights runs/cmp_s0/runs/mvss-posegraph/checkpoint.pt --seed 0
    OMP_NUM_THREADS=1 python benchmarks/study_error_modes.py --seed 0        # the shipped pretrained network
    OMP_NUM_THREADS=1 python benchmarks/study_error_modes.py --seed 0 --source geometric
"""
from __future__ import annotations

import argparse

import numpy as np


def repairs(gt: np.ndarray, pred: np.ndarray) -> dict[str, np.ndarray]:
    """The prediction as it is and with the oracle merge / drop / both (see the module docstring)."""
    gt = np.where(gt < 0, 0, gt)
    ids = np.unique(pred[pred > 0])
    owner = np.zeros(int(pred.max()) + 1, dtype=np.int64)
    for j in ids:
        hist = np.bincount(gt[pred == j])
        owner[j] = int(np.argmax(hist[1:]) + 1) if hist[1:].sum() >= 0.5 * hist.sum() else 0
    merged_id = np.where(owner > 0, owner + int(pred.max()) + 1, np.arange(len(owner)))   # one id per object
    out = {"as is": pred, "merge": np.where(pred > 0, merged_id[np.maximum(pred, 0)], 0)}
    out["drop"] = np.where((pred > 0) & (owner[np.maximum(pred, 0)] > 0), pred, 0)
    out["both"] = np.where(out["drop"] > 0, out["merge"], 0)
    return out


def error_counts(gt: np.ndarray, pred: np.ndarray) -> tuple[int, int, int]:
    """(objects, objects split over two or more clusters, clusters mostly on the background)."""
    gt = np.where(gt < 0, 0, gt)
    objects, split, false = 0, 0, 0
    for i in np.unique(gt[gt > 0]):
        m = gt == i
        counts = np.bincount(pred[m & (pred > 0)], minlength=1)
        objects += 1
        split += int((counts > 0.1 * m.sum()).sum() >= 2)
    for j in np.unique(pred[pred > 0]):
        q = pred == j
        false += int((q & (gt > 0)).sum() < 0.5 * q.sum())
    return objects, split, false


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", help="segmentation checkpoint (default: the shipped pretrained one)")
    ap.add_argument("--seed", type=int, default=0, help="benchmark seed")
    ap.add_argument("--domain", default="target", choices=("target", "clutter"))
    ap.add_argument("--every", type=int, default=4, help="score every n-th frame")
    ap.add_argument("--source", default="net", choices=("net", "geometric"),
                    help="the network's clusters, or the geometric pseudo-labels the adaptation trains on")
    args = ap.parse_args()
    import torch

    from adapt.checkpoint import load_segmenter
    from adapt.mvss.compare import CompareConfig, render_benchmark
    from adapt.mvss.pseudo_labels import geometric_segments
    from adapt.mvss.views import prepare_views
    from mvss_geo.metrics import segmentation_prf

    torch.set_num_threads(1)
    seg = load_segmenter(args.weights)
    adapted, heldout = render_benchmark(CompareConfig(seed=args.seed, domain=args.domain))
    for split, sequences in (("adapted", adapted), ("held-out", heldout)):
        f: dict[str, list] = {}
        totals = np.zeros(3, dtype=np.int64)
        for si, seq in enumerate(sequences):
            indices = list(range(0, len(seq), args.every))
            if args.source == "net":
                pairs = zip((seq[i].labels for i in indices), seg.segment_batch([seq[i] for i in indices]))
            else:
                views = prepare_views(seq, si, indices, seg.size, seed=0)
                labels = geometric_segments(views, 0)
                pairs = ((np.asarray(v.labels), np.maximum(labels[k], 0)) for k, v in views.items())
            for gt, pred in pairs:
                for name, fixed in repairs(gt, pred).items():
                    f.setdefault(name, []).append(segmentation_prf(gt, fixed).overlap_f)
                totals += error_counts(gt, pred)
        scores = "  ".join(f"{name} {100 * np.mean(v):.1f}" for name, v in f.items())
        print(f"{args.source} {args.domain} seed {args.seed} {split:>8}: Overlap F {scores} | objects {totals[0]}, "
              f"split {totals[1]} ({100 * totals[1] / max(totals[0], 1):.0f} %), false clusters {totals[2]}")


if __name__ == "__main__":
    main()
