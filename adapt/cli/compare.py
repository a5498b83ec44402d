"""`mvss compare`: the paper's Table I rows and Table II gap sweep on the synthetic target benchmark."""
from __future__ import annotations

import argparse
import shlex
import sys

from adapt.cli.adapt import check_pose_options
from mvss_geo.command_line import positive_int

OUTPUTS = {"out": "folder"}
#: CompareConfig keys that only choose which rows run: a finished row stays valid when they change
#: (adapt.mvss.compare resumes row by row), so a rerun with other values resumes the folder
ROW_LIST_KEYS = ("poses", "gaps", "no_dense", "paper_row", "default_pose", "overlays", "ate_poses", "in_memory_scenes",
                 "ate_sweep", "pose_options", "repeats")


#: data-parallel: how long a rank waits for the others (rows with fewer pairs per step than processes, the
#: supervised fine-tune and the overlays run on rank 0 alone)
COLLECTIVE_TIMEOUT_S = 6 * 3600.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="report folder (report.md, report.json, plots, overlays, rows/, runs/, "
                   "run.json: docs/run-folders.md)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear --out first when it holds a comparison of other weights or settings")
    p.add_argument("--domain", choices=("target", "clutter"), default="target",
                   help="benchmark domain: target (objects apart on a table) or clutter (objects touching, stacked, "
                        "leaning, packed: geometry alone cannot separate them)")
    p.add_argument("--full", action="store_true",
                   help="full form: 8+8 scenes of 256 frames at 640x480, all pose sources, all gaps (hours on 2 cores)")
    p.add_argument("--adapt-scenes", type=int, default=None, help="target scenes adapted on (reduced: 2)")
    p.add_argument("--heldout-scenes", type=int, default=None, help="held-out target scenes (reduced: 2)")
    p.add_argument("--frames", type=positive_int, default=None, help="frames per scene (reduced: 64)")
    p.add_argument("--render-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="render resolution (reduced: 320 240)")
    p.add_argument("--poses", default=None, help="comma-separated pose sources of the MVSS rows (reduced: gt,posegraph; "
                                                 "e.g. gt,posegraph,rgbd,kiss,sfm)")
    p.add_argument("-o", "--pose-option", action="append", default=[], metavar="POSE:KEY=VALUE",
                   help="an option of one pose source's rows (JSON value), repeatable, e.g. "
                        "-o sfm:weights=adapt/weights/pose_synth_target.pt -o sfm:self_train_steps=200 (the names of `odometry run --backend NAME -o`)")
    p.add_argument("--ate-sweep", default=None, metavar="CM,CM,...",
                   help="pose-error sweep: MVSS rows adapted with ground-truth poses plus drift and noise of these "
                        "ATE levels (cm), e.g. 0.5,1,2,5,10; f_vs_ate.png plots F against ATE with every pose "
                        "source's row placed by its measured ATE")
    p.add_argument("--default-pose", default="posegraph", help="pose source of the ablation and gap rows")
    p.add_argument("--gaps", default=None, help="comma-separated gaps of the Table II sweep (reduced: 1,10,16)")
    p.add_argument("--ate-poses", default=None,
                   help="comma-separated pose sources tracked on the adapt scenes for the ATE table only "
                        "(reduced: rgbd,icp,kiss,model)")
    p.add_argument("--curve", default=None, metavar="K,K,...",
                   help="learning curve: score the held-out scenes during the default MVSS row's pass, after "
                        "K adapted scenes for each K (e.g. 2,8,32 with --adapt-scenes 100); curve.png and a table")
    p.add_argument("--in-memory-scenes", type=int, default=None,
                   help="with more adapt scenes than this (sequential order) each scene is rendered when used "
                        "instead of all up front, so memory does not grow with the scenes (default 16)")
    p.add_argument("--repeats", type=positive_int, default=None,
                   help="adapt the default MVSS row N times with adaptation seeds SEED..SEED+N-1 (SEED: "
                        "--adapt-option seed=, 0): the targets are computed on their mean, with the range of "
                        "single seeds (held-out F moves with the adaptation's seed); default 1")
    p.add_argument("--no-ablation", action="store_true", help="skip the MVSS-without-dense-loss row")
    p.add_argument("--no-paper-row", action="store_true",
                   help="skip the row of MVSS as published (AdaptConfig.paper(), default pose source)")
    p.add_argument("--eval-every", type=positive_int, default=None, help="evaluate every N-th frame (reduced: 4)")
    p.add_argument("--eval-max-frames", type=int, default=None, help="at most this many evaluated frames per scene")
    p.add_argument("--gap", type=positive_int, default=None, help="frame gap of the Table I MVSS rows; if omitted: AdaptConfig.gap, 10")
    p.add_argument("--max-pairs", type=positive_int, default=None, help="at most this many pairs per scene and run")
    p.add_argument("--lr", type=float, default=None, help="adaptation learning rate; if omitted: AdaptConfig.lr")
    p.add_argument("--pseudo-labels", choices=("network", "geometric", "fused", "oracle"), default=None,
                   help="pseudo-labels of every MVSS row (default: AdaptConfig's, fused); oracle = the ground "
                        "truth, a diagnostic ceiling of the recipe, not self-supervised")
    p.add_argument("--adapt-option", action="append", default=[], metavar="KEY=VALUE",
                   help="any AdaptConfig option for every MVSS row (JSON values), repeatable, e.g. "
                        "--adapt-option epochs=2 or --adapt-option teacher=ema; the paper row keeps the paper's recipe")
    p.add_argument("--weights", default=None, help="pretrained checkpoint; if omitted: the shipped one")
    p.add_argument("--supervised-weights", default=None, help="supervised checkpoint; if omitted: the shipped one")
    p.add_argument("--supervised-steps", type=int, default=0,
                   help="without a supervised checkpoint: fine-tune the pretrained one this many steps on the "
                        "adapt scenes' labels as the upper bound (0: skip the row)")
    p.add_argument("--seed", type=int, default=0, help="benchmark seed (scene layouts)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (per process when data-parallel: "
                   "`torchrun --nproc-per-node N -m adapt.cli compare ...`, docs/scale-out.md)")
    p.add_argument("--device", default="cpu", help="where the networks adapt and segment: cpu or cuda (cuda:N; "
                   "data-parallel: each process on GPU LOCAL_RANK, backend nccl); mean shift and tracking run "
                   "on the CPU")
    p.add_argument("--no-progress", action="store_true")


def build_config(args: argparse.Namespace):
    from adapt.mvss.compare import CompareConfig

    kw: dict = {"seed": args.seed, "domain": args.domain, "default_pose": args.default_pose, "no_dense": not args.no_ablation,
                "paper_row": not args.no_paper_row,
                "weights": args.weights, "supervised_weights": args.supervised_weights,
                "supervised_steps": args.supervised_steps}
    for name in ("adapt_scenes", "heldout_scenes", "frames", "eval_every", "eval_max_frames", "in_memory_scenes",
                 "repeats"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    if args.render_size:
        kw["render_size"] = tuple(args.render_size)
    if args.poses:
        kw["poses"] = tuple(x.strip() for x in args.poses.split(",") if x.strip())
    if args.pose_option:
        from mvss_geo.command_line import parse_key_values
        from mvss_geo.errors import ConfigError

        per_pose: dict = {}
        for item in args.pose_option:
            pose, sep, kv = item.partition(":")
            if not sep or "=" not in kv:
                raise ConfigError(f"--pose-option {item!r}: expected POSE:KEY=VALUE, e.g. sfm:self_train_steps=200")
            per_pose.setdefault(pose.strip(), {}).update(parse_key_values([kv], "--pose-option"))
        for pose, options in per_pose.items():
            check_pose_options(pose, options)
        kw["pose_options"] = per_pose
    if args.ate_sweep:
        kw["ate_sweep"] = tuple(float(x) for x in args.ate_sweep.split(",") if x.strip())
    if args.ate_poses is not None:
        kw["ate_poses"] = tuple(x.strip() for x in args.ate_poses.split(",") if x.strip())
    if args.gaps:
        kw["gaps"] = tuple(int(x) for x in args.gaps.split(","))
    if args.curve:
        kw["curve"] = tuple(int(x) for x in args.curve.split(",") if x.strip())
    adapt_kw = {}
    if args.lr is not None:
        adapt_kw["lr"] = args.lr
    if args.gap is not None:
        adapt_kw["gap"] = args.gap
    if args.pseudo_labels is not None:
        adapt_kw["pseudo_labels"] = args.pseudo_labels
    if args.max_pairs is not None:
        adapt_kw["max_pairs_per_sequence"] = args.max_pairs
    if args.adapt_option:
        from adapt.mvss.config import AdaptConfig
        from mvss_geo.command_line import parse_key_values

        extra = parse_key_values(args.adapt_option, "--adapt-option")
        AdaptConfig.from_dict(extra)  # an unknown key is an error here, naming it
        adapt_kw.update(extra)
    kw["adapt"] = adapt_kw
    return CompareConfig.full(**kw) if args.full else CompareConfig(**kw)


def run(args: argparse.Namespace) -> int:
    import contextlib

    import torch

    from adapt.mvss import distributed
    from adapt.mvss.compare import run_compare
    from adapt.mvss.report import write_report
    from adapt.segmenter import torch_device

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = build_config(args)
    # a process group only under torchrun (WORLD_SIZE > 1); the other ranks may wait long for rank 0 alone
    torch_device(args.device)
    distributed.init_from_env(args.device, timeout_s=COLLECTIVE_TIMEOUT_S)
    writer = distributed.is_writer()

    def show(row: dict) -> None:
        h = row["heldout_scenes"]
        print(f"{row['name']:>28}: held-out Overlap F {h['overlap_f']:.1f}  Boundary F {h['boundary_f']:.1f}"
              + (f"  ATE {100 * row['ate_m']:.2f} cm" if row.get("ate_m") is not None else ""), flush=True)

    try:
        manifest = distributed.on_writer(lambda: claim_run_dir(args, cfg)) or contextlib.nullcontext()
        with manifest:
            report = run_compare(cfg, args.out, progress=writer and not args.no_progress, on_row=show,
                                 device=args.device)
            paths = distributed.on_writer(lambda: write_report(
                report, args.out, command="mvss " + " ".join(shlex.quote(a) for a in sys.argv[1:])))
    finally:
        distributed.shutdown()
    if not writer:
        return 0
    t = report["targets"].get("heldout_scenes", {})
    rec = t.get("overlap_f_gap_recovered")
    print(f"held-out: gap recovered {'n/a' if rec is None else f'{100 * rec:.0f} %'}, "
          f"Boundary F change {t.get('boundary_f_change', float('nan')):+.1f}")
    print(f"report: {paths['md']}")
    return 0


def claim_run_dir(args: argparse.Namespace, cfg):
    """The run manifest of OUT (mvss_geo.run_manifest), checked before any row runs: a folder of other
    weights or benchmark settings stops here, unchanged (the list of rows may change)."""
    from pathlib import Path

    from adapt.checkpoint import DEFAULT_WEIGHTS
    from adapt.mvss.compare import supervised_weights
    from mvss_geo.run_manifest import file_input, prepare_run_dir

    options = cfg.to_dict()
    rows = {k: options.pop(k) for k in ROW_LIST_KEYS}
    options.pop("weights")
    options.pop("supervised_weights")
    sup = Path(cfg.supervised_weights or supervised_weights(cfg.domain))
    inputs = {"weights": file_input(cfg.weights or DEFAULT_WEIGHTS),
              "supervised_weights": file_input(sup) if sup.is_file() else None}
    return prepare_run_dir(args.out, "mvss compare", inputs, options, overwrite=args.overwrite, info={"rows": rows})
