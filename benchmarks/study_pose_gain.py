"""Does a learned pose network get the size of the motion right, and is its loss to blame if not?

1. Gain: for frame pairs (i, i + gap) of a sequence with ground truth, the network's relative pose
   against the true one: the least-squares factor s in `predicted ~ s * true`, for the translation
   and for the rotation vector separately, and the mean error relative to the true motion. s < 1:
   the network shrinks the motion.
2. Loss scan (`--scan`): the photometric loss of the same pairs evaluated at the true motion scaled
   by s (no network involved), for the loss variants of `adapt.pose.losses`. A minimum away from
   s = 1 would mean the loss itself is biased.

    OMP_NUM_THREADS=1 python benchmarks/study_pose_gain.py --weights W.pt --scan SEQ [SEQ ...]
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from adapt.pose.data import pair_batch, prepare_frame
from adapt.pose.losses import PoseLossConfig, photometric_loss
from adapt.pose.source import SfMPoseSource
from mvss_geo.datasets import open_sequence
from mvss_geo.geometry import relative_pose, scale_motion

SCALES = np.array([0.0, 0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5])
LOSSES = {
    "ssim+automask": PoseLossConfig(photometric="ssim", auto_mask=True, use_exp=False),
    "ssim": PoseLossConfig(photometric="ssim", use_exp=False),
    "l1": PoseLossConfig(photometric="l1", use_exp=False),
    "ssim+automask, 1 scale": PoseLossConfig(photometric="ssim", auto_mask=True, use_exp=False, scales=1),
}


def gain(pred: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """(least-squares s in pred ~ s * true, mean |pred - true| / mean |true|) over rows."""
    s = float((pred * true).sum() / max((true * true).sum(), 1e-12))
    err = float(np.linalg.norm(pred - true, axis=1).mean() / max(np.linalg.norm(true, axis=1).mean(), 1e-12))
    return s, err


def network_gain(src: SfMPoseSource, seq, gaps, every: int) -> list[str]:
    gt = np.asarray(seq.gt_poses, dtype=np.float64)
    out = []
    for gap in gaps:
        t_true, t_pred, r_true, r_pred = [], [], [], []
        for i in range(0, len(seq) - gap, every):
            rel = src.estimate(seq[i], seq[i + gap])
            T = relative_pose(gt[i], gt[i + gap])  # T_b_a, the convention of RelativePose
            t_true.append(T[:3, 3]); t_pred.append(rel.T_b_a[:3, 3])
            r_true.append(Rotation.from_matrix(T[:3, :3]).as_rotvec())
            r_pred.append(Rotation.from_matrix(rel.T_b_a[:3, :3]).as_rotvec())
        (st, et), (sr, er) = gain(np.array(t_pred), np.array(t_true)), gain(np.array(r_pred), np.array(r_true))
        out.append(f"gap {gap}: |t| {1000 * np.linalg.norm(t_true, axis=1).mean():.1f} mm, translation gain "
                   f"{st:.2f} (error {et:.2f}); rotation {np.degrees(np.linalg.norm(r_true, axis=1).mean()):.2f} deg, "
                   f"gain {sr:.2f} (error {er:.2f}); {len(t_true)} pairs")
    return out


def loss_scan(seq, size: tuple[int, int], gap: int, every: int) -> list[str]:
    gt = np.asarray(seq.gt_poses, dtype=np.float64)
    totals = {k: np.zeros(len(SCALES)) for k in LOSSES}
    for i in range(0, len(seq) - gap, every):
        batch = pair_batch([(prepare_frame(seq[i], size), prepare_frame(seq[i + gap], size))])
        T = relative_pose(gt[i], gt[i + gap])  # target (i) points into the reference (i + gap) camera
        for j, s in enumerate(SCALES):
            Tt = torch.tensor(scale_motion(T, s), dtype=torch.float32)[None]
            for name, cfg in LOSSES.items():
                totals[name][j] += float(photometric_loss(batch["target"], batch["ref"], batch["depth_t"], batch["K"],
                                                          Tt, None, cfg)[0])
    lines = []
    for name, v in totals.items():
        curve = " ".join(f"{s:g}:{x / v.max():.3f}" for s, x in zip(SCALES, v))
        lines.append(f"{name}: lowest at s = {SCALES[v.argmin()]:g} | loss / max: {curve}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("sequences", nargs="+", metavar="SEQ", help="sequences with ground-truth poses")
    p.add_argument("--weights", help="exported pose weights (mvss export-pose); omit for the loss scan only")
    p.add_argument("--gaps", default="1,4", help="frame gaps of the gain pairs")
    p.add_argument("--every", type=int, default=2, help="gain: every N-th start frame (loss scan: every 3N-th)")
    p.add_argument("--scan", action="store_true", help="also scan the loss along the true motion")
    p.add_argument("--scan-gap", type=int, default=2)
    p.add_argument("--size", default="160x120", help="loss scan resolution WIDTHxHEIGHT")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    size = tuple(int(x) for x in args.size.lower().split("x"))
    src = SfMPoseSource(weights=args.weights, threads=args.threads) if args.weights else None
    for path in args.sequences:
        seq = open_sequence(path)
        if seq.gt_poses is None:
            raise SystemExit(f"{path}: no ground-truth poses")
        print(f"== {path} ({len(seq)} frames)")
        if src is not None:
            for line in network_gain(src, seq, [int(g) for g in args.gaps.split(",")], args.every):
                print("  " + line)
        if args.scan:
            for line in loss_scan(seq, size, args.scan_gap, 3 * args.every):
                print("  loss " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
