"""`mvss pretrain`: train the segmentation embedding network with ground-truth labels (UCN losses).

--domain pretrain: the TOD-like pretraining (the shipped checkpoint);
--domain target --data ROOT --split adapt: the fully supervised upper bound;
--domain clutter --init WEIGHTS: the supervised network of the cluttered domain (docs/synth.md).
Frames come from a GraspNet-layout root (--data) or are rendered on the fly
(--scenes x --views); --cache keeps the resized samples for the next run.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mvss_geo.command_line import positive_int

OUTPUTS = {"out": "file", "export": "file", "cache": "file"}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, e.g. 160x120, got {text!r}") from None
    return w, h


def add_arguments(p: argparse.ArgumentParser) -> None:
    from adapt.seg_config import TrainConfig

    cfg = TrainConfig()
    p.add_argument("--domain", choices=("pretrain", "target", "clutter"), default="pretrain",
                   help="synthetic domain of the on-the-fly renders (and the default --split of --data)")
    p.add_argument("--data", help="GraspNet-layout root to read labelled frames from (default: render on the fly)")
    p.add_argument("--split", help="split of --data (default: train for pretrain, adapt for target)")
    p.add_argument("--every", type=positive_int, default=1, help="use every N-th frame of each --data scene")
    p.add_argument("--scenes", type=int, default=600, help="scenes to render on the fly")
    p.add_argument("--views", type=int, default=4, help="views per rendered scene")
    p.add_argument("--data-seed", type=int, nargs="+", default=[0], metavar="SEED",
                   help="seed(s) of the rendered scenes (as mvss synth --seed); several seeds: --scenes layouts of each")
    p.add_argument("--render-size", type=_size, default=(320, 240), help="ray-casting size of on-the-fly renders")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="SynthConfig option of the on-the-fly renders, e.g. --set textures=true")
    p.add_argument("--cache", help=".npz of the resized samples: loaded if present (same settings), else written")
    p.add_argument("--network", default="small", help="network configuration (small, ucn)")
    p.add_argument("--size", type=_size, default=(160, 120), help="network input size WxH")
    p.add_argument("--init", metavar="WEIGHTS", help="start from these weights (a checkpoint or exported weights of "
                   "the same --network) instead of a random initialisation; their mean-shift options are kept")
    p.add_argument("--steps", type=int, default=cfg.steps, help="steps of the learning-rate schedule")
    p.add_argument("--until", type=int, default=None, metavar="STEP",
                   help="stop after this step of the --steps schedule (default: all of it); --resume continues")
    p.add_argument("--batch-size", type=int, default=cfg.batch_size)
    p.add_argument("--lr", type=float, default=cfg.lr)
    p.add_argument("--seed", type=int, default=cfg.seed, help="training seed")
    p.add_argument("--no-augment", action="store_true", help="no depth noise / dropout / colour jitter / flips")
    p.add_argument("--checkpoint-every", type=int, default=cfg.checkpoint_every)
    p.add_argument("--out", required=True, help="checkpoint (with training state, for --resume)")
    p.add_argument("--resume", action="store_true", help="continue from --out")
    p.add_argument("--export", help="also write the weights alone (small, shippable) here at the end")
    p.add_argument("--tune-on", metavar="ROOT", help="after training, pick kappa / merge distance / valid-depth share of the mean shift "
                   "by Overlap F on this labelled root (use the training domain, not the evaluation split)")
    p.add_argument("--tune-split", default="all", help="split of --tune-on")
    p.add_argument("--tune-every", type=positive_int, default=1, help="every N-th frame of --tune-on scenes")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def _samples(args: argparse.Namespace):
    from adapt.train_seg import SegSamples, dataset_samples, render_samples
    from mvss_geo.command_line import parse_key_values
    from mvss_geo.errors import ConfigError

    overrides = parse_key_values(args.set, "--set")
    if len(set(args.data_seed)) != len(args.data_seed):
        raise ConfigError(f"--data-seed: a seed given twice ({args.data_seed}) would repeat its scenes")
    if args.data:
        split = args.split or ("train" if args.domain == "pretrain" else "adapt")
        key = {"data": str(Path(args.data).resolve()), "split": split, "every": args.every, "size": list(args.size)}
    else:
        seeds = args.data_seed[0] if len(args.data_seed) == 1 else list(args.data_seed)   # one seed: old cache key
        key = {"domain": args.domain, "scenes": args.scenes, "views": args.views, "seed": seeds,
               "render_size": list(args.render_size), "size": list(args.size), "overrides": overrides}
    if args.cache and Path(args.cache).is_file():
        meta_path = Path(args.cache + ".json")
        stored = json.loads(meta_path.read_text()) if meta_path.is_file() else None
        if stored != key:
            raise ConfigError(f"{args.cache}: cache made with other settings {stored}, asked {key}; "
                              f"remove it or use another --cache")
        return SegSamples.load(args.cache), key
    if args.data:
        samples = dataset_samples(args.data, key["split"], args.size, args.every)
    else:
        samples = None
        for seed in args.data_seed:
            part = render_samples(args.domain, args.scenes, args.views, seed, args.size, args.render_size, overrides)
            if len(args.data_seed) > 1:
                part.names = [f"seed_{seed}/{n}" for n in part.names]
            samples = part if samples is None else samples.concat(part)
    if args.cache:
        from mvss_geo.io_utils import atomic_write_json

        samples.save(args.cache)
        atomic_write_json(args.cache + ".json", key)
    return samples, key


def run(args: argparse.Namespace) -> int:
    import torch

    from adapt.networks import build_network
    from adapt.train_seg import TrainConfig, export_weights, train_segmentation

    torch.set_num_threads(max(1, args.threads))
    t0 = time.time()
    samples, key = _samples(args)
    t_data = time.time() - t0
    print(f"{len(samples)} training images at {samples.size[0]}x{samples.size[1]} ({t_data:.0f} s to prepare)")
    torch.manual_seed(args.seed)
    net = build_network(args.network)
    clustering = None
    if args.init and not args.resume:
        from adapt.checkpoint import load_network, read_checkpoint

        net = load_network(args.init, net)
        clustering = read_checkpoint(args.init)["segmenter"]["clustering"]   # kept unless --tune-on replaces them
    cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                      augment=not args.no_augment, checkpoint_every=args.checkpoint_every)
    meta = {"command": "mvss pretrain", "domain": args.domain, "data": key, "init": args.init,
            "created": time.strftime("%Y-%m-%d %H:%M:%S")}
    res = train_segmentation(net, samples, cfg, out=args.out, resume=args.resume, clustering=clustering,
                             meta=meta, until=args.until)
    print(f"{res.steps_done} steps in {res.seconds:.0f} s ({res.skipped_steps} skipped), "
          f"final loss {res.last_loss:.4f}; checkpoint {args.out}")
    if args.tune_on:
        from adapt.checkpoint import load_segmenter, set_checkpoint_clustering
        from adapt.train_seg import tune_clustering
        from mvss_geo.seg_eval import iter_frames, split_sequences

        seg = load_segmenter(args.out)
        frames = list(iter_frames(split_sequences(args.tune_on, args.tune_split), args.tune_every))
        best, table = tune_clustering(seg, frames)
        for opts, f, bf in table:
            print(f"  kappa {opts['kappa']:g} merge {opts['merge_dist']:g} valid {opts['min_valid_fraction']:g}: "
                  f"Overlap F {100 * f:.1f}, Boundary F {100 * bf:.1f}")
        print(f"clustering chosen on {args.tune_on} ({args.tune_split}, {len(frames)} frames): "
              f"kappa {best['kappa']:g}, merge_dist {best['merge_dist']:g}, "
              f"min_valid_fraction {best['min_valid_fraction']:g}")
        set_checkpoint_clustering(args.out, best, note={"clustering_tuned_on": {
            "root": str(args.tune_on), "split": args.tune_split, "every": args.tune_every, "frames": len(frames)}})
    if args.export:
        export_weights(args.out, args.export, meta={"train_seconds": round(res.seconds),
                                                    "data_seconds": round(t_data)})
        print(f"weights: {args.export}")
    return 0
