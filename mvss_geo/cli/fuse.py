"""`mvss fuse SEQUENCE --pose P --out DIR`: per-frame segments fused into 3D instances and rendered back.

Writes DIR/labels/NAME.png (16-bit: 0 background, 1..K instance, 65535 ignore), DIR/overlay/NAME.png
(RGB | input segments | fused, captioned), DIR/instances.ply (coloured voxel centres of the
instances) and DIR/summary.json (instances, views per instance, pixels labelled / ignored per
frame, timings).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mvss_geo.command_line import DEPTH_AS_STORED_HELP, FRAMES_HELP, INTRINSICS_HELP

IGNORE_PNG = 65535  # the ignore label (-1) in the 16-bit label PNGs


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sequence", help="sequence folder (any layout open_sequence reads)")
    p.add_argument("--pose", default="posegraph",
                   help="pose source: gt (the sequence's own poses) or any odometry backend (posegraph, rgbd, ...)")
    p.add_argument("-o", "--pose-option", action="append", default=[], metavar="KEY=VALUE",
                   help="option of the pose source (values parsed as JSON), repeatable")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--labels", default="geometric",
                   help="per-frame segments to fuse: geometric (table plane + Euclidean clusters), gt (the "
                        "sequence's own labels, a check), or a folder of label PNGs named like the frames "
                        "(as `mvss segment` writes in OUT/labels; 16-bit 65535 = ignore)")
    p.add_argument("--layout", default="auto", help="reader layout (auto, graspnet, 7scenes, tum, folder)")
    p.add_argument("--scene", type=int, help="scene id when SEQUENCE is a GraspNet root")
    p.add_argument("--frames", default=None, help=FRAMES_HELP)
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|JSON", help=INTRINSICS_HELP)
    p.add_argument("--depth-as-stored", action="store_true", help=DEPTH_AS_STORED_HELP)
    p.add_argument("--voxel", type=float, default=None, help="voxel edge in metres (FusionConfig.voxel_m)")
    p.add_argument("--min-views", type=int, default=None, help="drop instances paired in fewer frames")
    p.add_argument("--fusion-option", action="append", default=[], metavar="KEY=VALUE",
                   help="any other FusionConfig option, e.g. min_margin=0.4; an unknown key is an error")
    p.add_argument("--ply-background", action="store_true", help="also write the background voxels (grey) to the .ply")
    p.add_argument("--no-overlays", action="store_true", help="skip the overlay PNGs")


def poses_of(sequence, name: str, options: dict) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(N x 4 x 4 camera-to-world, N bool valid, N reasons) of a sequence from pose source `name`."""
    from mvss_geo.errors import DataError

    if name == "gt":
        gt = sequence.gt_poses
        if gt is None:
            raise DataError(f"{sequence.name or sequence.path}: --pose gt needs the sequence's own poses; it has none")
        valid = np.all(np.isfinite(gt.reshape(len(gt), -1)), axis=1)
        return gt, valid, ["" if v else "no pose" for v in valid]
    from mvss_geo.errors import ConfigError
    from odometry.registry import create

    try:
        source = create(name, **options)
    except TypeError as exc:  # a keyword the backend's constructor does not take
        raise ConfigError(f"--pose {name} -o: {exc}") from None
    source.open3d_threads = 1  # the same trajectory on every run
    traj = source.track(sequence, progress=True)
    reasons = list(traj.reasons) or [""] * len(traj)
    return np.asarray(traj.T_world_cam), np.asarray(traj.valid, dtype=bool), reasons


def read_label_png(path: Path) -> np.ndarray:
    """A label PNG -> H x W int32 (16-bit 65535 -> -1 ignore)."""
    import cv2

    from mvss_geo.errors import DataError

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: cannot read the label image")
    if img.ndim != 2:
        raise DataError(f"{path}: a label image must have one channel, this one has shape {img.shape}")
    lab = img.astype(np.int32)
    if img.dtype == np.uint16:
        lab[img == IGNORE_PNG] = -1
    return lab


def label_source(spec: str, sequence):
    """Callable (index, frame) -> labels for --labels SPEC."""
    from mvss_geo.errors import DataError
    from mvss_geo.seg_eval import safe_name

    if spec == "geometric":
        from mvss_geo.geometric_segmenter import GeometricSegmenter

        seg = GeometricSegmenter()
        return lambda i, frame: seg.segment(frame)
    if spec == "gt":
        def gt(i, frame):
            if frame.labels is None:
                raise DataError(f"{frame.name or i}: --labels gt needs the sequence's labels; this frame has none")
            return frame.labels
        return gt
    folder = Path(spec)
    if not folder.is_dir():
        raise DataError(f"--labels {spec}: not 'geometric', 'gt' or a folder of label PNGs")
    if (folder / "labels").is_dir() and not any(folder.glob("*.png")):
        folder = folder / "labels"  # the OUT folder of `mvss segment` / `mvss fuse`
    missing = [n for n in sequence.frame_names if not (folder / f"{safe_name(n)}.png").is_file()]
    if len(missing) == len(sequence.frame_names):
        raise DataError(f"{folder}: no label PNG named like the frames (expected e.g. {safe_name(missing[0])}.png)")
    return lambda i, frame: (read_label_png(folder / f"{safe_name(sequence.frame_names[i])}.png")
                             if (folder / f"{safe_name(sequence.frame_names[i])}.png").is_file() else None)


def captioned(tiles: list[np.ndarray], captions: list[str]) -> np.ndarray:
    """Tiles side by side, each with its caption in a black box at the top left."""
    import cv2

    out = []
    for t, c in zip(tiles, captions):
        t = np.ascontiguousarray(t.copy())
        (tw, th), base = cv2.getTextSize(c, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
        cv2.rectangle(t, (0, 0), (tw + 6, th + base + 4), (0, 0, 0), -1)
        cv2.putText(t, c, (3, th + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        out.append(t)
    return np.concatenate(out, axis=1)


def run(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from mvss_geo.command_line import parse_key_values, reader_options, select_frames
    from mvss_geo.datasets import open_sequence
    from mvss_geo.io_utils import atomic_imwrite, atomic_write_json
    from mvss_geo.label_fusion import FusionConfig, fuse_labels, write_instances_ply
    from mvss_geo.seg_eval import overlay_labels, safe_name

    t_start = time.perf_counter()
    opts = parse_key_values(args.fusion_option, "--fusion-option")
    if args.voxel is not None:
        opts["voxel_m"] = args.voxel
    if args.min_views is not None:
        opts["min_views"] = args.min_views
    cfg = FusionConfig.from_dict(opts)
    seq = select_frames(open_sequence(args.sequence, args.layout, **({} if args.scene is None else {"scene": args.scene}),
                                      **reader_options(args.intrinsics, args.depth_as_stored)), args.frames)
    labels_of = label_source(args.labels, seq)
    out = Path(args.out)

    t0 = time.perf_counter()
    T, valid, reasons = poses_of(seq, args.pose, parse_key_values(args.pose_option, "--pose-option"))
    t_pose = time.perf_counter() - t0
    inputs: dict[int, np.ndarray] = {}  # the input segments, kept (compactly) for the overlays

    def labels(i, frame):
        lab = labels_of(i, frame)
        if lab is not None and not args.no_overlays:
            inputs[i] = lab.astype(np.int16 if -1 <= lab.min() and lab.max() < 32767 else np.int32)
        return lab

    fused = fuse_labels(seq, T, labels, valid, cfg, progress=lambda it: tqdm(it, total=len(seq), desc="fuse", unit="frame"))
    t1 = time.perf_counter()
    per_frame = []
    names = seq.frame_names
    for i in tqdm(range(len(seq)), desc="render", unit="frame"):
        frame = seq[i]
        lab = fused.render(frame.depth_m, frame.K, T[i]) if valid[i] else np.full((frame.height, frame.width), -1, np.int32)
        name = safe_name(names[i])
        atomic_imwrite(out / "labels" / f"{name}.png", np.where(lab < 0, IGNORE_PNG, lab).astype(np.uint16))
        rec = fused.frames[i]
        per_frame.append({"name": names[i], "fused": rec.fused, "reason": rec.reason or (reasons[i] if not valid[i] else ""),
                          "labelled": int(np.count_nonzero(lab >= 0)), "ignored": int(np.count_nonzero(lab < 0)),
                          "background": int(np.count_nonzero(lab == 0)),
                          "segments": int(len(rec.segment_ids)), "paired": rec.paired, "joined": rec.joined,
                          "new": rec.new})
        if not args.no_overlays:
            grey = np.full_like(frame.rgb, 90)
            inp = inputs.get(i)
            inp_tile = overlay_labels(frame.rgb, inp) if inp is not None else grey
            if inp is not None:
                inp_tile = cv2.resize(inp_tile, (frame.width, frame.height), interpolation=cv2.INTER_NEAREST)
            fused_tile = overlay_labels(frame.rgb, lab)
            fused_tile[lab < 0] = (0.5 * fused_tile[lab < 0] + 0.5 * grey[lab < 0]).astype(np.uint8)
            atomic_imwrite(out / "overlay" / f"{name}.png", captioned(
                [frame.rgb, inp_tile, fused_tile],
                [f"RGB {names[i]}", f"input ({args.labels if len(args.labels) < 20 else 'folder'})",
                 f"fused: {fused.n_instances} instances, grey = ignore"]))
    t_render = time.perf_counter() - t1
    ply = write_instances_ply(out / "instances.ply", fused, background=args.ply_background)
    summary = fused.summary()
    summary["seconds"].update({"poses": round(t_pose, 3), "render_write": round(t_render, 3),
                               "total": round(time.perf_counter() - t_start, 3)})
    summary.update({"sequence": str(args.sequence), "pose": args.pose, "labels": args.labels,
                    "frames": per_frame, "ply": str(ply)})
    atomic_write_json(out / "summary.json", summary)
    lab_px = sum(f["labelled"] for f in per_frame)
    all_px = lab_px + sum(f["ignored"] for f in per_frame)
    print(f"{summary['frames_fused']} of {len(seq)} frames fused: {fused.n_instances} instances "
          f"({len(fused.dropped)} dropped, seen in < {cfg.min_views} views), {100 * lab_px / max(all_px, 1):.1f} % "
          f"of pixels labelled; {1000 * fused.seconds['lift_associate_vote'] / max(len(seq), 1):.0f} ms per frame "
          f"(reading and segmenting included); "
          f"{out}/labels, {out}/overlay, {ply}, {out}/summary.json")
    if fused.empty:
        print(f"warning: the fused map is empty: {fused.reason}")
    return 0
