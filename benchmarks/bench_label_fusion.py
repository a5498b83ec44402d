"""Speed, memory and quality of the video-wide label fusion (mvss_geo.label_fusion).

Speed and memory (a 96-frame 320x240 synthetic target scene, ground-truth poses and labels):

    OMP_NUM_THREADS=1 python benchmarks/bench_label_fusion.py

prints the median milliseconds per frame of fusing (lift + associate + vote), of rendering one
frame, the one-off finish, and the peak memory (numpy allocations of the fusion, and the process).

Quality on held-out synthetic target scenes (ids 100.. of `mvss synth --seed S`), per-frame inputs
against their fused pseudo-labels, by Overlap / Boundary F against the ground truth:

    OMP_NUM_THREADS=1 python benchmarks/bench_label_fusion.py --quality --sources geometric,network \\
        --scenes 4 --seed 1 --frames 96

`network` is the shipped pretrained network's mean-shift clusters (imports torch). Columns: F of the
per-frame input, F of the fused labels (ignored pixels count as misses: the strict score), F of both
on the pixels the fusion labels ("labelled"), and the share of pixels labelled. `--variant JSON`
(repeatable) adds FusionConfig variants, each scored on the same inputs.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
import tracemalloc

import numpy as np

from mvss_geo.label_fusion import FusionConfig, LabelFusion, fuse_labels, render_labels
from mvss_geo.metrics.segmentation import segmentation_prf


def render(seed: int, frames: int, size: tuple[int, int]):
    from mvss_geo.synth import SynthConfig, render_scene

    return render_scene(SynthConfig.for_domain("target"), seed=seed, frames=frames, size=size)


def speed(args: argparse.Namespace) -> None:
    frames = render(args.scene_seed, args.frames, (args.width, args.height))
    T = np.stack([f.T_world_cam for f in frames])
    labels = [f.labels for f in frames]
    for rep in range(args.repeats):
        tracemalloc.start()
        fusion = LabelFusion(FusionConfig())
        per_frame = []
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            fusion.add(f.depth_m, f.K, T[i], labels[i], index=i)
            per_frame.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fused = fusion.result()
        t_finish = time.perf_counter() - t0
        render_t = []
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            fused.render(f.depth_m, f.K, T[i])
            render_t.append(time.perf_counter() - t0)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"repeat {rep}: {len(frames)} frames {args.width}x{args.height}: fuse median {1000 * statistics.median(per_frame):.1f} "
              f"ms/frame (max {1000 * max(per_frame):.1f}, total {sum(per_frame):.2f} s), finish {1000 * t_finish:.0f} ms, "
              f"render median {1000 * statistics.median(render_t):.1f} ms/frame; {len(fused.voxel_keys)} voxels, "
              f"{len(fusion.votes)} votes, {fused.n_instances} instances; fusion peak numpy memory {peak / 2**20:.0f} MB, "
              f"process peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB", flush=True)


def segment_all(source: str, frames, segmenters: dict) -> list[np.ndarray]:
    if source == "gt":
        return [f.labels for f in frames]
    if source not in segmenters:
        if source == "geometric":
            from mvss_geo.geometric_segmenter import GeometricSegmenter

            segmenters[source] = GeometricSegmenter()
        elif source == "network":
            import torch

            from adapt.checkpoint import load_segmenter

            torch.set_num_threads(1)
            segmenters[source] = load_segmenter()
        else:
            raise SystemExit(f"unknown source {source!r}: gt, geometric, network")
    seg = segmenters[source]
    return [seg.segment(f) for f in frames]


def poses_of(frames, name: str):
    T_gt = np.stack([f.T_world_cam for f in frames])
    if name == "gt":
        return T_gt, np.ones(len(frames), bool), 0.0
    from mvss_geo.frame import InMemorySequence
    from mvss_geo.metrics.trajectory import ate
    from odometry.registry import create

    src = create(name)
    src.open3d_threads = 1
    traj = src.track(InMemorySequence(frames=list(frames)), progress=False)
    return traj.T_world_cam, np.asarray(traj.valid, bool), float(ate(T_gt, traj.T_world_cam, align="se3").stats.rmse)


def scores(gt, pred) -> dict:
    strict = segmentation_prf(gt, pred)
    return {"overlap_f": strict.overlap_f, "boundary_f": strict.boundary_f}


def quality(args: argparse.Namespace) -> None:
    from mvss_geo.datasets.graspnet_writer import scene_seed

    variants = [json.loads(v) for v in args.variant] or [{}]
    rows, segmenters = [], {}
    for k in range(args.scenes):
        sid = 100 + k
        frames = render(scene_seed(args.seed, "target", sid), args.frames, (args.width, args.height))
        gt = [f.labels for f in frames]
        T, valid, ate_m = poses_of(frames, args.pose)
        for source in args.sources.split(","):
            t0 = time.perf_counter()
            inputs = segment_all(source, frames, segmenters)
            t_seg = time.perf_counter() - t0
            per = scores(gt, inputs)
            for vi, var in enumerate(variants):
                t0 = time.perf_counter()
                fused = fuse_labels(frames, T, inputs, valid, FusionConfig.from_dict(var))
                out = render_labels(fused, frames, T, valid)
                t_fuse = time.perf_counter() - t0
                fus = scores(gt, out)
                masked = [np.where(o < 0, -1, g) for o, g in zip(out, gt)]
                row = {"seed": args.seed, "scene": sid, "source": source, "variant": var, "pose": args.pose,
                       "ate_cm": 100 * ate_m, "input_f": per["overlap_f"], "fused_f": fus["overlap_f"],
                       "input_bf": per["boundary_f"], "fused_bf": fus["boundary_f"],
                       "input_f_labelled": segmentation_prf(masked, inputs).overlap_f,
                       "fused_f_labelled": segmentation_prf(masked, out).overlap_f,
                       "labelled": float(np.mean([np.mean(o >= 0) for o in out])),
                       "instances": fused.n_instances, "true_objects": int(len(np.unique(np.concatenate(
                           [g.ravel() for g in gt]))) - 1), "seconds_segment": t_seg, "seconds_fuse": t_fuse}
                rows.append(row)
                print(f"seed {args.seed} scene {sid} {source:9s} {json.dumps(var):40s} pose {args.pose} "
                      f"(ATE {row['ate_cm']:.2f} cm): F input {100 * row['input_f']:.1f} fused {100 * row['fused_f']:.1f} | "
                      f"labelled: input {100 * row['input_f_labelled']:.1f} fused {100 * row['fused_f_labelled']:.1f} "
                      f"({100 * row['labelled']:.0f} % labelled) | BF input {100 * row['input_bf']:.1f} fused "
                      f"{100 * row['fused_bf']:.1f} | {row['instances']} instances / {row['true_objects']} objects",
                      flush=True)
    print("\nsummary (mean / worst scene of fused - input, Overlap F points):")
    for source in args.sources.split(","):
        for var in variants:
            sel = [r for r in rows if r["source"] == source and r["variant"] == var]
            d = [100 * (r["fused_f"] - r["input_f"]) for r in sel]
            dl = [100 * (r["fused_f_labelled"] - r["input_f_labelled"]) for r in sel]
            print(f"  {source:9s} {json.dumps(var):40s} input F {100 * np.mean([r['input_f'] for r in sel]):.1f} "
                  f"fused F {100 * np.mean([r['fused_f'] for r in sel]):.1f}: diff mean {np.mean(d):+.1f} worst "
                  f"{min(d):+.1f}; labelled-pixel diff mean {np.mean(dl):+.1f} worst {min(dl):+.1f}; "
                  f"labelled {100 * np.mean([r['labelled'] for r in sel]):.0f} %")
    if args.out:
        from mvss_geo.io_utils import atomic_write_json

        atomic_write_json(args.out, {"rows": rows})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quality", action="store_true", help="score fused vs per-frame labels on held-out scenes")
    ap.add_argument("--frames", type=int, default=96)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--repeats", type=int, default=3, help="speed: repeats of the whole fusion")
    ap.add_argument("--scene-seed", type=int, default=7, help="speed: the scene rendered")
    ap.add_argument("--seed", type=int, default=1, help="quality: dataset seed (held-out scenes 100..)")
    ap.add_argument("--scenes", type=int, default=4, help="quality: held-out scenes")
    ap.add_argument("--sources", default="geometric,network", help="quality: comma list of gt, geometric, network")
    ap.add_argument("--pose", default="gt", help="quality: gt or an odometry backend name (tracked on the frames)")
    ap.add_argument("--variant", action="append", default=[], help="quality: FusionConfig options as JSON")
    ap.add_argument("--out", help="quality: also write the rows as JSON here")
    args = ap.parse_args()
    quality(args) if args.quality else speed(args)


if __name__ == "__main__":
    main()
