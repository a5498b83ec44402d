"""Quantised depth and the geometric segmenter: where a lattice is found, and what smoothing it changes.

For every `--every`-th frame of each sequence: whether its depth lies on an inverse-depth lattice
(`mvss_geo.depth_quantisation.quantisation_step`) at the segmenter's working resolution (every 2nd
pixel) and at the trainer's (160 px wide, nearest), the step found, and the geometric segmenter's
segments per frame without and with the smoothing (`GeometricSegmenter(dequantise_radius=0)` against the
default). A labelled sequence (a synthetic GraspNet scene) also gets Overlap / Boundary F both ways.
The median cost of detecting and smoothing one working-resolution frame is printed last. `--png PATH`
writes the first frame of the first sequence as RGB | segments without | with the smoothing.

    OMP_NUM_THREADS=1 python benchmarks/study_depth_quantisation.py ../shared/data/7scenes-redkitchen \
        ../shared/data/tote-sample ../shared/data/ucn-demo --every 10 --png docs/img/kitchen_quantised_depth.png
    # a labelled check: synthetic scenes with the sensor's disparity rounding and no noise after it, far away
    mvss synth --domain target --scenes 4 --frames 16 --split heldout --seed S --depth-noise 0 \
        --set 'radius_m=[1.4,2.4]' --out runs/quant/heldout_sS
    OMP_NUM_THREADS=1 python benchmarks/study_depth_quantisation.py runs/quant/heldout_sS/scenes/scene_01* --every 1
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def write_comparison(path: str, rgb: np.ndarray, without: np.ndarray, with_smoothing: np.ndarray) -> None:
    """RGB | segments without | with the smoothing, captioned, halved, as a PNG (written atomically)."""
    import cv2

    from mvss_geo.cli.fuse import captioned
    from mvss_geo.io_utils import atomic_imwrite
    from mvss_geo.seg_eval import overlay_labels

    tiles = [rgb, overlay_labels(rgb, without), overlay_labels(rgb, with_smoothing)]
    tiles = [cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA) for t in tiles]
    names = ["RGB", f"without: {int(without.max())} segments", f"smoothed: {int(with_smoothing.max())} segments"]
    atomic_imwrite(path, captioned(tiles, names))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sequences", nargs="+", help="RGB-D sequence folders (any layout open_sequence reads)")
    p.add_argument("--every", type=int, default=10)
    p.add_argument("--png", help="write RGB | without | with smoothing of the first frame here")
    args = p.parse_args()
    from adapt.preprocess import resize_frame_arrays
    from mvss_geo.datasets import open_sequence
    from mvss_geo.depth_quantisation import quantisation_step, smooth_quantised
    from mvss_geo.geometric_segmenter import GeometricSegmenter
    from mvss_geo.metrics import mean_scores, segmentation_prf

    raw, default = GeometricSegmenter(dequantise_radius=0), GeometricSegmenter()
    costs = []
    labelled = {"raw": [], "default": []}
    for path in args.sequences:
        seq = open_sequence(path)
        found, found160, steps, n_raw, n_default = [], [], [], [], []
        for i in range(0, len(seq), args.every):
            f = seq[i]
            work = np.where(np.isfinite(f.depth_m), f.depth_m, 0)[::2, ::2].astype(np.float32)
            t0 = time.perf_counter()
            step = quantisation_step(work)
            if step > 0:
                smooth_quantised(work, step)
            costs.append(time.perf_counter() - t0)
            found.append(step > 0)
            steps.append(step)
            found160.append(quantisation_step(resize_frame_arrays(f, (160, 120))[1]) > 0)
            a, b = raw.segment(f), default.segment(f)
            if args.png and path == args.sequences[0] and i == 0:
                write_comparison(args.png, f.rgb, a, b)
            n_raw.append(int(a.max()))
            n_default.append(int(b.max()))
            if f.labels is not None:
                labelled["raw"].append(segmentation_prf(f.labels, a))
                labelled["default"].append(segmentation_prf(f.labels, b))
        s = np.array(steps)
        step_text = f"step {1000 * np.median(s[s > 0]):.2f} mm/m^2" if (s > 0).any() else "no lattice"
        print(f"{path}: {len(found)} frames; lattice found in {100 * np.mean(found):.0f} % at the working "
              f"resolution, {100 * np.mean(found160):.0f} % at 160x120 ({step_text}); segments per frame "
              f"{np.mean(n_raw):.1f} without smoothing, {np.mean(n_default):.1f} with")
    for name, scores in labelled.items():
        if scores:
            m = mean_scores(scores)
            print(f"labelled frames, {name}: Overlap F {100 * m.overlap_f:.1f}, Boundary F {100 * m.boundary_f:.1f} "
                  f"({len(scores)} images)")
    print(f"detect + smooth one working-resolution frame: median {1000 * np.median(costs):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
