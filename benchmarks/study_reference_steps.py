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

import numpy as np

from mvss_geo.datasets import open_sequence
from mvss_geo.metrics.trajectory import ate


def cloud(frame, voxel: float, depth_max: float):
    import open3d as o3d

    d = frame.depth_m.astype(np.float32)
    K = frame.K
    v, u = np.nonzero((d > 0.1) & (d < depth_max))
    z = d[v, u]
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64))).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(5 * voxel, 30))
    return pc


def main(argv=None) -> int:
    import open3d as o3d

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
    reg = o3d.pipelines.registration
    rows = []
    prev = cloud(seq[0], args.voxel, args.depth_max)
    for i in range(1, len(seq)):
        cur = cloud(seq[i], args.voxel, args.depth_max)
        T_ref = np.linalg.inv(gt[i - 1]) @ gt[i]  # frame i's camera -> frame i-1's
        fit_ref = reg.evaluate_registration(cur, prev, args.max_distance, T_ref).fitness
        res = reg.registration_icp(cur, prev, 2.5 * args.max_distance, T_ref,
                                   reg.TransformationEstimationPointToPlane())
        moved = float(np.linalg.norm(res.transformation[:3, 3] - T_ref[:3, 3]))
        fit_icp = reg.evaluate_registration(cur, prev, args.max_distance, res.transformation).fitness
        rows.append((i, float(np.linalg.norm(T_ref[:3, 3])), fit_ref, fit_icp, moved, res.transformation))
        prev = cur
    moved_all = np.array([r[4] for r in rows])
    print(f"{seq.name or args.sequence}: {len(rows)} steps; ICP moves the reference step by median "
          f"{1000 * np.median(moved_all):.1f} mm, 95th percentile {1000 * np.percentile(moved_all, 95):.1f} mm")
    print("step        reference step  fitness ref -> refined  refinement moves  ATE of the reference with the step replaced")
    for i, step, fr, fi, mv, T in sorted(rows, key=lambda r: -r[4])[: args.top]:
        fixed = gt.copy()
        fixed[i:] = np.einsum("ij,njk->nik", gt[i - 1] @ T @ np.linalg.inv(gt[i]), gt[i:])
        print(f"{i - 1:4d} -> {i:<4d}  {1000 * step:8.1f} mm      {fr:.3f} -> {fi:.3f}       {1000 * mv:7.1f} mm"
              f"        {100 * ate(gt, fixed).stats.rmse:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
