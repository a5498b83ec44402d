"""`mvss synth`: render synthetic tabletop RGB-D scenes into a GraspNet-layout folder."""
from __future__ import annotations

import argparse
import json

OUTPUTS = {"out": "folder"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--domain", choices=("target", "clutter", "pretrain"), default="target",
                   help="target: GraspNet-like sequences; clutter: the same with the objects in contact "
                        "(touching, stacked, leaning, packed in a tray); pretrain: TOD-like random views")
    p.add_argument("--scenes", type=int, default=1, help="scenes per split")
    p.add_argument("--frames", type=int, default=256, help="frames per scene")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (scene seeds derive from it)")
    p.add_argument("--out", required=True, help="output root (scenes/scene_XXXX/kinect/...)")
    p.add_argument("--split", default="all",
                   help="adapt | heldout (target, clutter), train (pretrain), or all (--scenes of each)")
    p.add_argument("--width", type=int, default=640, help="image width (K is scaled from 640x480)")
    p.add_argument("--height", type=int, default=480, help="image height")
    p.add_argument("--families", help="comma-separated object families (default: the domain's)")
    p.add_argument("--no-textures", action="store_true", help="flat colours on objects")
    p.add_argument("--no-table-texture", action="store_true", help="flat colours on table and floor")
    p.add_argument("--no-sensor", action="store_true", help="clean depth and colour (no Kinect model)")
    p.add_argument("--depth-noise", type=float, help="multiplier of the depth noise sigma (1 = default)")
    p.add_argument("--color-noise", type=float, help="colour noise sigma on 0..255")
    p.add_argument("--png-level", type=int, default=1, choices=range(0, 10), metavar="0-9",
                   help="zlib level of rgb/depth PNGs (0: stored, fastest, about 2x larger)")
    p.add_argument("--config", help="JSON file of SynthConfig options (applied before the flags)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="any SynthConfig option, e.g. --set texture_prob=0.5 --set 'holes=[0,8]'")


def build_config(args: argparse.Namespace):
    from mvss_geo.command_line import parse_key_values
    from mvss_geo.errors import ConfigError
    from mvss_geo.synth import SynthConfig

    over: dict = {}
    if args.config:
        try:
            with open(args.config) as fh:
                over.update(json.load(fh))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{args.config}: cannot read the config: {exc}") from None
        over.pop("domain", None)
    over.update(parse_key_values(args.set, "--set"))
    if args.families:
        over["families"] = [f.strip() for f in args.families.split(",") if f.strip()]
    if args.no_textures:
        over["textures"] = False
    if args.no_table_texture:
        over["table_texture"] = False
    if args.no_sensor:
        over["sensor"] = False
    if args.color_noise is not None:
        over["color_noise"] = args.color_noise
    cfg = SynthConfig.for_domain(args.domain, **over)
    if args.depth_noise is not None:
        cfg = cfg.replace(depth_noise_base_m=cfg.depth_noise_base_m * args.depth_noise,
                          depth_noise_z2=cfg.depth_noise_z2 * args.depth_noise)
    return cfg


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mvss_geo.datasets.graspnet_writer import split_scene_ids, write_dataset
    from mvss_geo.errors import ConfigError

    if args.scenes < 1 or args.frames < 1 or args.width < 8 or args.height < 8:
        raise ConfigError(f"need --scenes >= 1, --frames >= 1 and a size of at least 8x8, got {args.scenes}, "
                          f"{args.frames}, {args.width}x{args.height}")
    cfg = build_config(args)
    n = len(split_scene_ids(cfg.domain, args.split, args.scenes))
    with tqdm(total=n * args.frames, unit="frame", desc=f"synth {cfg.domain}") as bar:
        ids = write_dataset(args.out, cfg, args.scenes, args.frames, args.seed, args.split,
                            (args.width, args.height), progress=bar.update,
                            png_level=args.png_level)
    print(f"{len(ids)} scenes ({args.frames} frames, {args.width}x{args.height}, domain {cfg.domain}) in {args.out}: "
          f"scene ids {ids[0]}..{ids[-1]}; splits in {args.out}/splits.json")
    return 0
