"""Does a sequence's reference trajectory agree with its own depth images, step by step?

For each consecutive frame pair, the two depth clouds (1 cm voxels) are put together with the
reference's relative pose and with that pose refined by point-to-plane ICP. Where the reference is
right, both give the same fitness (share of points with a neighbour within 2 cm) and the refinement
barely moves; a step where the refinement moves by centimetres and the fitness rises sharply is a
step the depth does not support (e.g. a glitch in the reference). Prints the worst steps and, for
each, what the ATE of the reference against itself with that step replaced by the refined one is.

    OMP_NUM_THREADS=1 python benchmarks/study_reference_steps.py ../shared/data/7scenes-redkitchen
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from mvss_geo.datasets import open_sequence
from mvss_geo.geometry import depth_to_points, relative_pose
from mvss_geo.metrics.trajectory import ate


def cloud(frame, voxel: float, depth_max: float):
    """The frame's depth (up to depth_max) as a voxel-downsampled Open3D cloud with normals."""
    import open3d as o3d

    depth = np.where(frame.depth_m < depth_max, frame.depth_m, 0.0)
    pts = depth_to_points(depth, frame.K)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64))).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(5 * voxel, 30))
    return pc


@dataclass
class StepCheck:
    """One reference step (frame `index - 1` -> `index`) checked against the two depth clouds."""

    index: int
    step_m: float          # length of the reference's step
    fitness_reference: float
    fitness_refined: float
    moved_m: float         # how far ICP moves the reference step
    T_refined: np.ndarray  # refined T_prev_cur (frame index's camera -> frame index-1's)


def check_reference_steps(seq, voxel: float = 0.01, depth_max: float = 3.0, max_distance: float = 0.02,
                          indices: Optional[Sequence[int]] = None) -> list[StepCheck]:
    """Check the reference's consecutive steps (frames `indices`, default all) against the depth."""
    import open3d as o3d

    gt = np.asarray(seq.gt_poses, dtype=np.float64)
    reg = o3d.pipelines.registration
    idx = list(range(len(seq))) if indices is None else list(indices)
    out = []
    prev = cloud(seq[idx[0]], voxel, depth_max)
    for a, b in zip(idx[:-1], idx[1:]):
        cur = cloud(seq[b], voxel, depth_max)
        T_ref = relative_pose(gt[b], gt[a])  # frame b's camera -> frame a's
        fit_ref = reg.evaluate_registration(cur, prev, max_distance, T_ref).fitness
        res = reg.registration_icp(cur, prev, 2.5 * max_distance, T_ref, reg.TransformationEstimationPointToPlane())
        fit_icp = reg.evaluate_registration(cur, prev, max_distance, res.transformation).fitness
        out.append(StepCheck(b, float(np.linalg.norm(T_ref[:3, 3])), float(fit_ref), float(fit_icp),
                             float(np.linalg.norm(res.transformation[:3, 3] - T_ref[:3, 3])),
                             np.asarray(res.transformation)))
        prev = cur
    return out


def replace_step(gt: np.ndarray, index: int, T_prev_cur: np.ndarray) -> np.ndarray:
    """The reference with step index-1 -> index replaced by T_prev_cur (later poses moved rigidly)."""
    fixed = np.array(gt, dtype=np.float64, copy=True)
    fixed[index:] = np.einsum("ij,njk->nik", gt[index - 1] @ T_prev_cur @ np.linalg.inv(gt[index]), gt[index:])
    return fixed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("sequence")
    p.add_argument("--voxel", type=float, default=0.01)
    p.add_argument("--depth-max", type=float, default=3.0)
    p.add_argument("--max-distance", type=float, default=0.02, help="fitness inlier distance (m)")
    p.add_argument("--top", type=int, default=5, help="how many of the worst steps to list")
    args = p.parse_args(argv)
    seq = open_sequence(args.sequence)
    if seq.gt_poses is None:
        raise SystemExit(f"{args.sequence}: no reference poses")
    gt = np.asarray(seq.gt_poses, dtype=np.float64)
    rows = check_reference_steps(seq, args.voxel, args.depth_max, args.max_distance)
    moved = np.array([r.moved_m for r in rows])
    print(f"{seq.name or args.sequence}: {len(rows)} steps; ICP moves the reference step by median "
          f"{1000 * np.median(moved):.1f} mm, 95th percentile {1000 * np.percentile(moved, 95):.1f} mm")
    print("step        reference step  fitness ref -> refined  refinement moves  ATE of the reference with the step replaced")
    for r in sorted(rows, key=lambda r: -r.moved_m)[: args.top]:
        fixed = replace_step(gt, r.index, r.T_refined)
        print(f"{r.index - 1:4d} -> {r.index:<4d}  {1000 * r.step_m:8.1f} mm      {r.fitness_reference:.3f} -> "
              f"{r.fitness_refined:.3f}       {1000 * r.moved_m:7.1f} mm        {100 * ate(gt, fixed).stats.rmse:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
