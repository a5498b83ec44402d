"""Speed and memory of one MVSS adaptation run (the default recipe), end to end, with the time split by stage.

    python benchmarks/bench_adapt.py [--pose posegraph] [--frames 96] [--size 320 240] [--threads 2]
                                     [--adapt-option KEY=VALUE ...]

Renders one synthetic target scene in memory (rendering is not timed), then runs
`adapt.mvss.trainer.adapt` with the shipped pretrained network at its default
input resolution: pose tracking, view preparation, pseudo-labels (fusion), forward,
association, losses and the optimiser steps are all inside the timed run. Peak memory is this process's
ru_maxrss (it includes the rendered scene and the Python/torch/Open3D runtime).
Prints one JSON line, with the CPU time per pair (load-independent; with --threads 1 its inverse
is the pair rate of one idle core).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pose", default="posegraph")
    p.add_argument("--frames", type=int, default=96)
    p.add_argument("--size", type=int, nargs=2, default=(320, 240))
    p.add_argument("--scene", type=int, default=100)
    p.add_argument("--gap", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--weights", default=None)
    p.add_argument("--adapt-option", action="append", default=[], metavar="KEY=VALUE",
                   help="AdaptConfig option (JSON value), repeatable")
    args = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    from adapt.checkpoint import load_segmenter
    from adapt.mvss.config import AdaptConfig
    from adapt.mvss.trainer import adapt
    from mvss_geo.datasets.graspnet_writer import scene_seed
    from adapt.mvss.compare import target_config
    from mvss_geo.synth import render_sequence

    t0 = time.perf_counter()
    seq = render_sequence(target_config(args.frames), scene_seed(0, "target", args.scene), args.frames,
                          tuple(args.size))
    render_s = time.perf_counter() - t0
    seg = load_segmenter(args.weights)
    cpu0 = time.process_time()
    from mvss_geo.command_line import parse_key_values

    extra = parse_key_values(args.adapt_option, "--adapt-option")
    res = adapt([seq], seg, AdaptConfig.from_dict({**AdaptConfig().to_dict(), "pose": args.pose, "gap": args.gap,
                                                    "checkpoint_every": 0, **extra}), out_dir=None)
    cpu_s = time.process_time() - cpu0
    d = res.as_dict()
    n = max(d["pairs"], 1)
    out = {
        "pose": args.pose, "frames": args.frames, "render_size": list(args.size), "network_size": list(seg.size),
        "threads": args.threads, "steps": d["steps"], "pairs": d["pairs"], "trained": d["trained"],
        "skipped_pose": d["skipped_pose"], "options": extra,
        "pairs_per_second": round(d["pairs_per_second"], 3), "wall_seconds": round(d["wall_seconds"], 2),
        # CPU seconds of this process per pair: independent of other processes' load; with one
        # thread, 1 / cpu_seconds_per_pair is the rate an idle core would give
        "cpu_seconds_per_pair": round(cpu_s / n, 3),
        "ms_per_pair_by_stage": {k: round(1000 * v / n, 1) for k, v in d["seconds_by_stage"].items()},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "render_seconds": round(render_s, 2), "cpu_count": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
