"""Data-parallel adaptation speed: training pairs per second with 1 and 2 processes, and a projection of
the paper's 100-scene pass on 8 processes.

    OMP_NUM_THREADS=1 python benchmarks/bench_distributed.py [--scenes 2] [--frames 24] [--size 160 120]
                                                             [--steps 8] [--pairs-per-step 4] [--repeats 1]

Renders the scenes once (not timed), then runs `adapt.mvss.trainer.adapt` (default recipe, replay of
pretrain-domain images included; ground-truth poses so that tracking is not part of the numbers) with the shipped pretrained network, once in one
process and once in 2 processes started as torchrun starts them (gloo, env:// on localhost), each
process single-threaded. Timed: the optimiser steps (`MVSSTrainer.train_step`, collectives included)
on rank 0; preparation (views, pseudo-labels: the trainer's prepare, pose and pseudo_labels stages) is
reported apart, and the rendering of the replay pool (once per process) is in neither. After training, the 2 ranks time the
communication of one step: the gradient all-reduce (the network's parameters, float32) and the
per-step object gathers (trained-pair counts, log record).

Projection (printed as such): the paper's pass, 100 scenes x 256 frames at gap 10 = 24,600 pairs,
times the recipe's epochs, on 8 processes with a global batch of 8 (pairs_per_step must be >= the
process count): steps x (per-pair CPU time of one process + communication), with the all-reduce scaled
by the ring factor 2(W-1)/W against the measured 2-rank one and the gathers by W-1. Assumes one core
(or GPU) per process, no slower than the one measured here, and no tracking time.
Prints one JSON line per run and the projection.

    OMP_NUM_THREADS=1 python benchmarks/bench_distributed.py --compare [--scenes 2] [--frames 24] [--size 160 120]
                                                             [--steps 8] [--pairs-per-step 4]

`mvss compare` instead: a small comparison (pretrained, supervised and one MVSS row with ground-truth
poses, `--scenes` adapt and as many held-out scenes, the adaptation `--steps` long) run in one process and
in 2 (each a fresh output folder): wall seconds of the whole command, rendering and scoring included,
each process's CPU seconds, and rank 0's wall seconds of rendering, scoring and adapting (from the
report); the rows' scores of the two runs are checked to be the same.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENES, PAPER_FRAMES, PAPER_GAP = 100, 256, 10


def worker(scenes_path: str, result_path: str, options: dict) -> None:
    """One process of a run (WORLD_SIZE etc. in the environment for the data-parallel one)."""
    import torch
    import torch.distributed as dist

    from adapt.checkpoint import load_segmenter
    from adapt.mvss import distributed
    from adapt.mvss.config import AdaptConfig
    from adapt.mvss.trainer import MVSSTrainer, adapt

    torch.set_num_threads(1)
    dp = distributed.init_from_env("cpu")
    step_seconds, step_cpu = [], []
    step = MVSSTrainer.train_step

    def timed(self, *a, **kw):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return step(self, *a, **kw)
        finally:
            step_seconds.append(time.perf_counter() - t0)
            step_cpu.append(time.process_time() - c0)

    MVSSTrainer.train_step = timed
    scenes = pickle.loads(Path(scenes_path).read_bytes())
    seg = load_segmenter(None)
    cfg = AdaptConfig.from_dict({**AdaptConfig().to_dict(), "pose": "gt", "steps": options["steps"],
                                 "pairs_per_step": options["pairs_per_step"], "checkpoint_every": 0})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        res = adapt(scenes, seg, cfg, out_dir=Path(out))
    wall = time.perf_counter() - t0
    comm = {}
    if dp is not None:
        grad = torch.zeros(sum(p.numel() for p in seg.network.parameters()))
        rec = {"step": 0, "pairs": [{"sequence": 0, "r": 1, "t": 11, "matched": 3, "objects_r": 4,
                                     "objects_t": 4}] * options["pairs_per_step"], "losses": {"intra": 0.1}}
        ar, ga = [], []
        for _ in range(30):
            dist.barrier()
            t = time.perf_counter()
            dist.all_reduce(grad)
            ar.append(time.perf_counter() - t)
            dist.barrier()
            t = time.perf_counter()
            dp.all_gather(2)
            dp.all_gather(rec)
            ga.append(time.perf_counter() - t)
        comm = {"allreduce_ms": 1e3 * statistics.median(ar), "gathers_ms": 1e3 * statistics.median(ga),
                "gradient_mb": grad.numel() * 4 / 1e6}
        distributed.shutdown()
    if distributed.is_writer() and (dp is None or dp.rank == 0):
        s = res.seconds
        Path(result_path).write_text(json.dumps({
            "processes": dp.world_size if dp else 1, "pairs": res.pairs, "trained": res.trained,
            "replay_images": cfg.replay_images,
            "train_s": sum(step_seconds), "pairs_per_s": res.pairs / sum(step_seconds),
            "train_cpu_s": sum(step_cpu), "cpu_pairs_per_s": res.pairs / sum(step_cpu),
            "prepare_s": s["prepare"] + s["pose"] + s["pseudo_labels"], "wall_s": wall, **comm,
            "frames": sum(len(x) for x in scenes)}))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(n: int, scenes_path: Path, options: dict, timeout_s: float) -> dict:
    result = scenes_path.parent / f"result_{n}.json"
    code = (f"import sys; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import bench_distributed as b; "
            f"b.worker({str(scenes_path)!r}, {str(result)!r}, {options!r})")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    if n > 1:
        env.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port()), WORLD_SIZE=str(n))
    procs = [subprocess.Popen([sys.executable, "-c", code],
                              env={**env, **({"RANK": str(r), "LOCAL_RANK": str(r)} if n > 1 else {})})
             for r in range(n)]
    try:
        codes = [p.wait(timeout=timeout_s) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    if any(codes):
        raise SystemExit(f"a process of the {n}-process run exited with {codes}")
    return json.loads(result.read_text())


def compare_run(n: int, argv: list[str], timeout_s: float) -> dict:
    """`python -m adapt.cli compare ARGV` in n processes: wall seconds, CPU seconds of each process, rows."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    if n > 1:
        env.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port()), WORLD_SIZE=str(n))
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "adapt.cli", "compare", *argv], stdout=subprocess.DEVNULL,
                              env={**env, **({"RANK": str(r), "LOCAL_RANK": str(r)} if n > 1 else {})})
             for r in range(n)]
    cpu, codes = {}, {}
    deadline = time.monotonic() + timeout_s
    while len(codes) < n:
        if time.monotonic() > deadline:
            for p in procs:
                p.kill()
            raise SystemExit(f"the {n}-process compare did not finish in {timeout_s:.0f} s")
        for r, p in enumerate(procs):
            if r in codes:
                continue
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid:
                codes[r], cpu[r] = os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime
                p.returncode = codes[r]
        time.sleep(0.2)
    wall = time.perf_counter() - t0
    if any(codes.values()):
        raise SystemExit(f"a process of the {n}-process compare exited with {codes}")
    report = json.loads((Path(argv[argv.index("--out") + 1]) / "report.json").read_text())
    rows = {r["name"]: {k: r[k] for k in ("adapted_scenes", "heldout_scenes")} for r in report["rows"]}
    runs = [r["run"] for r in report["rows"] if "run" in r]
    return {"processes": n, "wall_s": wall, "cpu_s": [cpu[r] for r in range(n)], "rows": rows,
            "rank0_render_s": report["render_seconds"],
            "rank0_scoring_s": sum(r["eval_seconds"] for r in report["rows"]),
            "rank0_adapt_s": sum(r["wall_seconds"] for r in runs),
            "rank0_adapt_train_s": sum(r["seconds_by_stage"].get(k, 0.0) for r in runs
                                       for k in ("forward", "losses", "step", "association"))}


def bench_compare(args) -> int:
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (1, 2):
            argv = ["--out", str(Path(tmp) / f"compare_{n}"), "--adapt-scenes", str(args.scenes), "--heldout-scenes",
                    str(args.scenes), "--frames", str(args.frames), "--render-size", *map(str, args.size),
                    "--poses", "gt", "--default-pose", "gt", "--gaps", "10", "--no-ablation", "--no-paper-row",
                    "--ate-poses", "", "--adapt-option", f"steps={args.steps}", "--adapt-option",
                    f"pairs_per_step={args.pairs_per_step}", "--threads", "1", "--no-progress"]
            runs[n] = compare_run(n, argv, args.timeout)
            print(json.dumps({k: v for k, v in runs[n].items() if k != "rows"}))
    diffs = {f"{name}.{split}.{k}": abs(v - runs[2]["rows"][name][split][k])
             for name, row in runs[1]["rows"].items() for split, scores in row.items() for k, v in scores.items()}
    worst = max(diffs, key=diffs.get)
    same = diffs[worst] == 0.0
    print(f"mvss compare ({len(runs[1]['rows'])} rows): wall 1 process {runs[1]['wall_s']:.1f} s, 2 processes "
          f"{runs[2]['wall_s']:.1f} s (ratio {runs[1]['wall_s'] / runs[2]['wall_s']:.2f}); CPU seconds "
          f"{runs[1]['cpu_s'][0]:.1f} vs {' + '.join(f'{c:.1f}' for c in runs[2]['cpu_s'])}; "
          f"rows' scores {'identical' if same else f'DIFFER (largest: {worst} by {diffs[worst]:.3g} points)'}")
    return 0 if same else 1


def project(one: dict, two: dict, world: int = 8, epochs: float = 4.0) -> dict:
    """The paper's pass on `world` processes from the measured per-pair cost and communication."""
    pairs = PAPER_SCENES * (PAPER_FRAMES - PAPER_GAP)
    visits = pairs * epochs
    per_pair_s = one["train_cpu_s"] / one["pairs"]      # CPU time: the cost on one idle core
    comm_s = (two["allreduce_ms"] * (2 * (world - 1) / world) + two["gathers_ms"] * (world - 1)) / 1e3
    steps = visits / world                      # global batch = world: one pair per process and step
    prepare_per_frame_s = one["prepare_s"] / one["frames"]
    return {"pairs": pairs, "epochs": epochs, "pair_visits": visits, "processes": world, "global_batch": world,
            "steps": steps, "per_pair_s": per_pair_s, "comm_per_step_s": comm_s,
            "train_hours": steps * (per_pair_s + comm_s) / 3600,
            "one_process_train_hours": visits * per_pair_s / 3600,
            "prepare_hours_per_process": PAPER_SCENES * PAPER_FRAMES / world * prepare_per_frame_s / 3600}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=2)
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--size", type=int, nargs=2, default=(160, 120), help="render size (the network's input size)")
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--pairs-per-step", type=int, default=4, help="global batch")
    p.add_argument("--repeats", type=int, default=1, help="runs per process count (medians are printed)")
    p.add_argument("--timeout", type=float, default=1800)
    p.add_argument("--compare", action="store_true", help="time `mvss compare` in 1 and 2 processes instead")
    args = p.parse_args(argv)
    if args.compare:
        return bench_compare(args)
    from adapt.mvss.compare import target_config
    from adapt.mvss.config import AdaptConfig
    from mvss_geo.datasets.graspnet_writer import scene_seed
    from mvss_geo.synth import render_sequence

    with tempfile.TemporaryDirectory() as tmp:
        scenes_path = Path(tmp) / "scenes.pkl"
        scenes = [render_sequence(target_config(args.frames), scene_seed(0, "target", s), args.frames,
                                  tuple(args.size)) for s in range(args.scenes)]
        scenes_path.write_bytes(pickle.dumps(scenes))
        options = {"steps": args.steps, "pairs_per_step": args.pairs_per_step}
        runs: dict[int, list[dict]] = {1: [], 2: []}
        for _ in range(args.repeats):
            for n in (1, 2):
                r = launch(n, scenes_path, options, args.timeout)
                runs[n].append(r)
                print(json.dumps(r))
    med = {n: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for n, rs in runs.items()}
    ratio = med[2]["pairs_per_s"] / med[1]["pairs_per_s"]
    cpu_ratio = med[2]["cpu_pairs_per_s"] / med[1]["cpu_pairs_per_s"]
    print(f"training pairs/s (wall): 1 process {med[1]['pairs_per_s']:.3f}, 2 processes {med[2]['pairs_per_s']:.3f} "
          f"(ratio {ratio:.2f}); per CPU second of rank 0 (one idle core per process): {med[1]['cpu_pairs_per_s']:.3f}"
          f" vs {med[2]['cpu_pairs_per_s']:.3f} (ratio {cpu_ratio:.2f}); 2-rank communication per step: all-reduce {med[2]['allreduce_ms']:.1f} ms "
          f"({med[2]['gradient_mb']:.2f} MB), gathers {med[2]['gathers_ms']:.1f} ms")
    pr = project(med[1], med[2], epochs=AdaptConfig().epochs)
    print(json.dumps({"projection": pr}))
    print(f"PROJECTION (not measured): the paper's pass ({pr['pairs']} pairs x {pr['epochs']:g} epochs) on "
          f"{pr['processes']} processes, global batch {pr['global_batch']}: {pr['steps']:.0f} steps x "
          f"({pr['per_pair_s']:.3f} s compute + {pr['comm_per_step_s'] * 1e3:.0f} ms communication) = "
          f"{pr['train_hours']:.1f} h of training (one process: {pr['one_process_train_hours']:.1f} h), plus "
          f"{pr['prepare_hours_per_process']:.1f} h of view and pseudo-label preparation per process "
          f"(tracking not included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
