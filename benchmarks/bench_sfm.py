"""Median time of one PoseExpNet training step (one target/reference pair, 4 scales, Adam) on the CPU.

    python benchmarks/bench_sfm.py [--size 320x240] [--batch 1] [--threads 2] [--steps 20]
    python benchmarks/bench_sfm.py --recommended     # the configuration of the shipped weights:
                                                     # --photometric ssim --auto-mask --no-exp --symmetric --pivot depth

Prints the median step time and the machine load around it (on a shared machine, compare against the
same-run reference, a forward pass only, not across runs).
Random images and depth; the timing does not depend on the content.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

from adapt.pose.losses import PoseLossConfig, pose_loss
from adapt.pose.network import PoseExpNet


def bench(size=(320, 240), batch=1, threads=2, steps=20, photometric="l1", auto_mask=False, use_exp=True,
          symmetric=False, pivot="none") -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    w, h = size
    net = PoseExpNet(output_exp=use_exp, symmetric=symmetric, pivot=pivot)
    opt = torch.optim.Adam(net.parameters(), lr=2e-4)
    tgt, ref = torch.rand(batch, 3, h, w), torch.rand(batch, 3, h, w)
    depth = 1 + torch.rand(batch, 1, h, w)
    K = torch.tensor([[w * 0.9, 0, w / 2 - 0.5], [0, w * 0.9, h / 2 - 0.5], [0, 0, 1]]).expand(batch, 3, 3)
    cfg = PoseLossConfig(photometric=photometric, auto_mask=auto_mask, use_exp=use_exp)
    step_t, fwd_t = [], []
    for i in range(steps + 3):
        t0 = time.perf_counter()
        out = pose_loss(net, tgt, ref, depth, K, cfg)
        opt.zero_grad(set_to_none=True)
        out.loss.backward()
        opt.step()
        if i >= 3:  # warm-up
            step_t.append(time.perf_counter() - t0)
        with torch.no_grad():
            t0 = time.perf_counter()
            net(tgt * 2 - 1, ref * 2 - 1)
            if i >= 3:
                fwd_t.append(time.perf_counter() - t0)
    return {"median_step_s": statistics.median(step_t), "min_step_s": min(step_t),
            "median_forward_s": statistics.median(fwd_t)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="320x240")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--photometric", choices=("l1", "ssim"), default="l1")
    p.add_argument("--auto-mask", action="store_true")
    p.add_argument("--no-exp", action="store_true")
    p.add_argument("--symmetric", action="store_true")
    p.add_argument("--pivot", choices=("none", "depth"), default="none")
    p.add_argument("--recommended", action="store_true", help="ssim + auto-mask + no-exp + symmetric + pivot depth")
    a = p.parse_args()
    if a.recommended:
        a.photometric, a.auto_mask, a.no_exp, a.symmetric, a.pivot = "ssim", True, True, True, "depth"
    size = tuple(int(x) for x in a.size.split("x"))
    load0 = os.getloadavg()[0]
    r = bench(size, a.batch, a.threads, a.steps, a.photometric, a.auto_mask, not a.no_exp, a.symmetric, a.pivot)
    load1 = os.getloadavg()[0]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, torch {torch.__version__}, "
          f"{a.threads} threads; load average {load0:.1f} -> {load1:.1f} (shared machine)")
    print(f"PoseExpNet train step, {a.batch} pair(s) at {size[0]}x{size[1]}, 4 scales, {a.photometric}"
          f"{' auto-mask' if a.auto_mask else ''}{' no-exp' if a.no_exp else ''}{' symmetric' if a.symmetric else ''}"
          f"{' pivot' if a.pivot != 'none' else ''}: "
          f"median {r['median_step_s']:.3f} s (min {r['min_step_s']:.3f} s); forward only {r['median_forward_s']:.3f} s; "
          f"step/forward {r['median_step_s'] / r['median_forward_s']:.1f}x; target < 0.3 s: "
          f"{'met' if r['median_step_s'] < 0.3 else 'NOT met'}")


if __name__ == "__main__":
    main()
