"""Can the network's clusters improve the geometric teacher's pseudo-labels? (offline, no training)

On labelled frames of a GraspNet-layout root (e.g. `mvss synth --domain target --scenes 6 --frames 64
--seed 0 --out runs/seg/target`), scores Overlap P/R/F and Boundary F of
- the pretrained network's segmentation, the geometric segmenter's (RANSAC table + Euclidean clusters);
- "split": each geometric component cut along the network's clusters where they split it into parts
  of at least `min_part` of its pixels (touching objects that geometry merges);
- "union": geometric objects plus the network's segments that geometry left as background
  (at most `max_overlap` of them on geometric objects, at most `max_area` of the image: not the table).

    OMP_NUM_THREADS=1 python benchmarks/study_pseudo_label_fusion.py runs/seg/target --split heldout
"""
from __future__ import annotations

import argparse

import numpy as np


def split_by_network(geo: np.ndarray, net: np.ndarray, min_part: float, min_px: int = 50) -> np.ndarray:
    from scipy.ndimage import distance_transform_edt

    out = np.zeros_like(geo)
    nxt = 1
    for c in np.unique(geo[geo > 0]):
        m = geo == c
        cnt = np.bincount(net[m].ravel(), minlength=int(net.max()) + 1)
        cnt[0] = 0
        parts = [k for k in np.nonzero(cnt)[0] if cnt[k] >= max(min_part * m.sum(), min_px)]
        if len(parts) <= 1:
            out[m] = nxt
            nxt += 1
            continue
        part = np.zeros_like(geo)
        for k in parts:
            part[m & (net == k)] = nxt
            nxt += 1
        idx = distance_transform_edt(part == 0, return_distances=False, return_indices=True)
        out[m] = part[idx[0], idx[1]][m]   # leftover pixels join the nearest part
    return out


def union_with_network(geo: np.ndarray, net: np.ndarray, max_overlap: float, max_area: float) -> np.ndarray:
    out = geo.copy()
    nxt = int(geo.max()) + 1
    for k in np.unique(net[net > 0]):
        m = net == k
        if m.sum() > max_area * m.size or (geo[m] > 0).mean() > max_overlap:
            continue
        out[m & (geo == 0)] = nxt
        nxt += 1
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", help="GraspNet-layout root with labels")
    p.add_argument("--split", default="heldout")
    p.add_argument("--every", type=int, default=8)
    p.add_argument("--weights", default=None, help="segmenter checkpoint (default: the shipped pretrained one)")
    args = p.parse_args()
    import torch

    from adapt.checkpoint import DEFAULT_WEIGHTS, load_segmenter
    from mvss_geo.geometric_segmenter import GeometricSegmenter
    from mvss_geo.metrics import segmentation_prf
    from mvss_geo.seg_eval import iter_frames, split_sequences

    torch.set_num_threads(1)
    frames = list(iter_frames(split_sequences(args.root, args.split), every=args.every))
    gts = [f.labels for f in frames]
    seg = load_segmenter(args.weights or str(DEFAULT_WEIGHTS))
    net = [seg.segment(f) for f in frames]
    geo = [GeometricSegmenter().segment(f) for f in frames]

    def show(name: str, preds) -> None:
        r = segmentation_prf(gts, preds)
        print(f"{name:28s} P {r.overlap_p * 100:5.1f}  R {r.overlap_r * 100:5.1f}  F {r.overlap_f * 100:5.1f}  "
              f"BF {r.boundary_f * 100:5.1f}")

    print(f"{len(frames)} frames of {args.root} ({args.split})")
    show("network", net)
    show("geometric", geo)
    for mp in (0.1, 0.2, 0.3):
        show(f"split, min_part {mp}", [split_by_network(g, n, mp) for g, n in zip(geo, net)])
    for mo, ma in ((0.05, 0.02), (0.1, 0.05), (0.3, 0.05)):
        show(f"union, overlap {mo} area {ma}", [union_with_network(g, n, mo, ma) for g, n in zip(geo, net)])
    covered = np.array([(gg[g == o] > 0).mean() for g, gg in zip(gts, geo) for o in np.unique(g[g > 0])])
    print(f"objects less than half covered by a geometric segment: {(covered < 0.5).mean() * 100:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
