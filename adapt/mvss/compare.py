"""The paper's Table I / Table II on the synthetic target benchmark (`mvss compare`).

Rows (Table I): the pretrained network, the supervised network (trained with
target labels: adapt/weights/seg_small_supervised.pt), MVSS self-supervised with each pose source, MVSS
as published (`AdaptConfig.paper()`, without this repository's background terms)
and MVSS without the dense loss. Table II: MVSS with the default pose source at
several frame gaps. Every MVSS row adapts the pretrained network in one online
pass over the "adapt" scenes (all of them, one after the other) and is
evaluated on those scenes and on the held-out target scenes (never seen).

Scenes are rendered in memory with `mvss_geo.synth` using the scene seeds of the
GraspNet-layout writer (adapt ids 0.., held-out ids 100..). Each finished row
is saved to OUT/rows/NAME.json, so an interrupted compare resumes where it stopped.

Under torchrun (`adapt.mvss.distributed`) every process renders the same benchmark, each row's
adaptation runs data-parallel, the scenes are scored and the ATE table tracked split over the
processes, and rank 0 alone writes the rows, the overlays and the report.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from adapt.checkpoint import DEFAULT_WEIGHTS, load_segmenter, read_checkpoint
from adapt.mvss import distributed
from adapt.mvss.config import PAPER_OVERRIDES, AdaptConfig
from adapt.mvss.evaluate import mean_ate, summarize
from adapt.mvss.pairs import PairSchedule, all_pairs
from adapt.mvss.trainer import CHECKPOINT, adapt
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDSequence
from mvss_geo.io_utils import atomic_write_json

log = logging.getLogger(__name__)

#: pose sources of the full form's MVSS rows: every name of mvss_geo.command_line.pose_source_names()
#: but the two baselines (identity, constant velocity)
ALL_POSES = ("gt", "posegraph", "rgbd", "icp", "kiss", "model", "fusion", "sfm")
ALL_GAPS = (1, 4, 7, 10, 13, 16)


@dataclass
class CompareConfig:
    """Size of the benchmark and the rows to run. Defaults: the reduced form (see docs/adaptation.md)."""

    seed: int = 0
    domain: str = "target"      # target | clutter (objects in contact: geometry alone cannot separate them)
    adapt_scenes: int = 2
    heldout_scenes: int = 2
    frames: int = 64
    render_size: tuple[int, int] = (320, 240)
    poses: tuple[str, ...] = ("gt", "posegraph")
    pose_options: dict = field(default_factory=dict)   # {pose name: its options}, e.g. {"sfm": {"weights": ...}}
    ate_sweep: tuple[float, ...] = ()  # cm: rows adapted with ground truth + drift/noise of this ATE (f_vs_ate.png)
    default_pose: str = "posegraph"
    gaps: tuple[int, ...] = (1, 10, 16)
    no_dense: bool = True
    paper_row: bool = True      # MVSS as published (AdaptConfig.paper(), default pose) next to this repository's default
    eval_every: int = 4
    eval_max_frames: Optional[int] = 16
    weights: Optional[str] = None
    supervised_weights: Optional[str] = None
    supervised_steps: int = 0   # no supervised checkpoint: fine-tune the pretrained one this long on the adapt labels
    adapt: dict = field(default_factory=dict)   # AdaptConfig overrides shared by every MVSS row
    overlays: int = 3
    ate_poses: tuple[str, ...] = ("rgbd", "icp", "kiss", "model")  # tracked for the ATE table only (no adaptation)
    curve: tuple[int, ...] = ()  # held-out F of the default MVSS row after this many adapted scenes (learning curve)
    in_memory_scenes: int = 16   # more adapt scenes (sequential order): render each on use instead of all up front
    repeats: int = 1             # the default MVSS row adapted this many times, adaptation seeds seed+0..seed+N-1

    @classmethod
    def full(cls, **kw) -> "CompareConfig":
        """The full form: 8 + 8 scenes of 256 frames at 640x480, every pose source, every gap."""
        base = dict(adapt_scenes=8, heldout_scenes=8, frames=256, render_size=(640, 480), poses=ALL_POSES,
                    gaps=ALL_GAPS, eval_every=8, eval_max_frames=None, ate_poses=())
        base.update(kw)
        return cls(**base)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["render_size"] = list(self.render_size)
        return d


#: benchmark domains: the target domain (objects apart on a table) and the cluttered one (objects in contact)
DOMAINS = ("target", "clutter")


def supervised_weights(domain: str) -> Path:
    """The shipped supervised upper bound of a benchmark domain."""
    from adapt.checkpoint import SUPERVISED_CLUTTER_WEIGHTS, SUPERVISED_WEIGHTS

    return SUPERVISED_WEIGHTS if domain == "target" else SUPERVISED_CLUTTER_WEIGHTS


def target_config(frames: int, domain: str = "target"):
    """The SynthConfig of a benchmark domain whose camera moves per frame as in a 256-frame scene.

    The generator spreads its arc (60-180 degrees) over however many frames are rendered;
    a shorter scene gets a proportionally shorter arc, so a gap of 10 frames means the
    same viewpoint change as in GraspNet's 256-frame videos.
    """
    from mvss_geo.synth import SynthConfig

    if domain not in DOMAINS:
        raise ConfigError(f"benchmark domain must be one of {list(DOMAINS)}, got {domain!r}")
    synth = SynthConfig.for_domain(domain)
    if frames < 256:
        synth = synth.replace(arc_deg=[a * frames / 256 for a in synth.arc_deg])
    return synth


class RenderedScene(RGBDSequence):
    """A benchmark scene rendered on first use; only the scene used last stays in memory.

    Long sequential passes (`mvss compare --adapt-scenes 64`) would otherwise hold every rendered
    scene (~54 MB per 64-frame scene at 320x240) at once. Rendering is deterministic, so a scene
    rendered again is the same scene.
    """

    _last: dict = {}  # {key: InMemorySequence}: at most one scene, shared by every RenderedScene

    def __init__(self, synth, seed: int, frames: int, size: tuple[int, int], name: str) -> None:
        self.path = Path("<render>")
        self.name = name
        self._args = (synth, seed, frames, tuple(size))
        self._key = repr(self._args)
        self._n = frames
        self._meta: dict = {}  # K, timestamps, names, poses: small, kept after the first render

    def _scene(self):
        from mvss_geo.synth import render_sequence

        if self._key not in RenderedScene._last:
            RenderedScene._last.clear()
            synth, seed, frames, size = self._args
            scene = render_sequence(synth, seed, frames, size)
            RenderedScene._last[self._key] = scene
            if not self._meta:
                self._meta = {"K": scene.K, "timestamps": scene.timestamps, "frame_names": scene.frame_names,
                              "gt_poses": scene.gt_poses}
        return RenderedScene._last[self._key]

    def _get(self, key: str):
        if not self._meta:
            self._scene()
        return self._meta[key]

    def __len__(self) -> int:
        return self._n

    def load(self, index: int):
        return self._scene().load(index)

    @property
    def K(self) -> np.ndarray:
        return self._get("K")

    @property
    def timestamps(self) -> np.ndarray:
        return self._get("timestamps")

    @property
    def frame_names(self) -> list[str]:
        return self._get("frame_names")

    @property
    def gt_poses(self):
        return self._get("gt_poses")


def render_benchmark(cfg: CompareConfig, progress: bool = False) -> tuple[list, list]:
    """(adapt sequences, held-out sequences). Rendered in memory, except the adapt scenes of a
    sequential pass over more than `cfg.in_memory_scenes` scenes (RenderedScene: on use)."""
    from mvss_geo.datasets.graspnet_writer import scene_seed, split_scene_ids
    from mvss_geo.synth import render_sequence

    synth = target_config(cfg.frames, cfg.domain)
    lazy = cfg.adapt_scenes > cfg.in_memory_scenes
    out = []
    for split, n in (("adapt", cfg.adapt_scenes), ("heldout", cfg.heldout_scenes)):
        seqs = []
        ids = split_scene_ids(cfg.domain, split, n)
        it = ids
        if progress and not (lazy and split == "adapt"):
            from tqdm import tqdm

            it = tqdm(ids, desc=f"render {split}", unit="scene")
        for sid in it:
            name = f"{cfg.domain}-{split}-{sid:04d}"
            seed = scene_seed(cfg.seed, cfg.domain, sid)
            if lazy and split == "adapt":
                seqs.append(RenderedScene(synth, seed, cfg.frames, tuple(cfg.render_size), name))
                continue
            seq = render_sequence(synth, seed, cfg.frames, tuple(cfg.render_size))
            seq.name = name
            seqs.append(seq)
        out.append(seqs)
    return out[0], out[1]


def row_plan(cfg: CompareConfig) -> list[tuple[str, Optional[dict]]]:
    """(row name, AdaptConfig overrides or None for the un-adapted rows) in report order."""
    rows: list[tuple[str, Optional[dict]]] = [("pretrained", None), ("supervised", None)]
    for p in cfg.poses:
        rows.append((f"mvss-{p}", {"pose": p, "pose_options": dict(cfg.pose_options.get(p, {}))}))
    for a in cfg.ate_sweep:
        rows.append((f"mvss-gt-ate{a:g}cm", {"pose": "gt", "pose_options": {"ate_m": a / 100.0, "seed": cfg.seed}}))
    default = {"pose": cfg.default_pose, "pose_options": dict(cfg.pose_options.get(cfg.default_pose, {}))}
    base_seed = int(cfg.adapt.get("seed", AdaptConfig().seed))
    for k in range(1, cfg.repeats):
        rows.append((f"mvss-{cfg.default_pose}-seed{base_seed + k}", {**default, "seed": base_seed + k}))
    if cfg.paper_row:
        rows.append((f"mvss-{cfg.default_pose}-paper", {**default, **PAPER_OVERRIDES}))
    if cfg.no_dense:
        rows.append((f"mvss-{cfg.default_pose}-nodense", {**default, "w_dense": 0.0}))
    default_gap = AdaptConfig().gap
    for g in cfg.gaps:
        if g != cfg.adapt.get("gap", default_gap):
            rows.append((f"mvss-{cfg.default_pose}-gap{g}", {**default, "gap": g}))
    return rows


def run_compare(cfg: CompareConfig, out_dir: Path, progress: bool = False,
                on_row: Optional[Callable[[dict], None]] = None, device: str = "cpu") -> dict:
    """Run every row of `cfg` (skipping rows already in OUT/rows) and return the report dict.

    device: where the networks adapt and segment ("cpu", "cuda"); not part of a row's settings, so rows
    finished on another device are reused. Data-parallel (torchrun): every rank returns the same report;
    `on_row` is called on rank 0 only."""
    out_dir = Path(out_dir)
    if distributed.current() is not None:   # data-parallel: this rank's device (its GPU LOCAL_RANK)
        device = str(distributed.current().device)

    def start() -> None:
        (out_dir / "rows").mkdir(parents=True, exist_ok=True)
        atomic_write_json(out_dir / "compare_config.json", cfg.to_dict())

    distributed.on_writer(start)
    t0 = time.perf_counter()
    adapt_seqs, held_seqs = render_benchmark(cfg, progress)
    render_s = time.perf_counter() - t0
    weights = cfg.weights or str(DEFAULT_WEIGHTS)
    sup = cfg.supervised_weights or str(supervised_weights(cfg.domain))
    rows = []
    for name, overrides in row_plan(cfg):
        path = out_dir / "rows" / f"{name}.json"
        done = distributed.from_writer(lambda: _finished_row(path, cfg, name, overrides))
        if done is not None:
            rows.append(done)
            continue
        if name == "supervised" and not distributed.from_writer(lambda: Path(sup).is_file()):
            if not cfg.supervised_steps:
                log.warning("no supervised checkpoint at %s: row skipped (see --supervised-steps)", sup)
                continue
            tuned = out_dir / "supervised_finetuned.pt"
            distributed.on_writer(lambda: finetune_supervised(weights, adapt_seqs, cfg.supervised_steps, tuned))
            sup = str(tuned)
        def run_row() -> dict:
            return _run_row(name, overrides, cfg, weights if name != "supervised" else sup,
                            adapt_seqs, held_seqs, out_dir, progress, device)

        if overrides is not None and row_config(cfg, overrides).pairs_per_step < distributed.world_size():
            log.info("row %s: fewer pairs per step than processes: adapted by rank 0 alone", name)
            row = distributed.alone_on_writer(run_row)
        else:
            row = run_row()
        row["row_key"] = _row_key(cfg, name)
        distributed.on_writer(lambda: atomic_write_json(path, row))
        rows.append(row)
        if on_row and distributed.is_writer():
            on_row(row)
    ate_table = ate_only(cfg, adapt_seqs, out_dir)
    report = {"config": cfg.to_dict(), "render_seconds": render_s, "rows": rows, "ate_only": ate_table,
              "scenes": {"adapt": [s.name for s in adapt_seqs], "heldout": [s.name for s in held_seqs]}}
    report["targets"] = targets(rows, cfg)
    return report


def row_config(cfg: CompareConfig, overrides: dict) -> AdaptConfig:
    """The AdaptConfig of an MVSS row (no intermediate checkpoints: a row is resumed as a whole)."""
    return AdaptConfig.from_dict({**AdaptConfig().to_dict(), **cfg.adapt, **overrides, "checkpoint_every": 0})


def _finished_row(path: Path, cfg: CompareConfig, name: str, overrides: Optional[dict] = None) -> Optional[dict]:
    """The row saved at `path` when it was made with the settings of `cfg` and, for an MVSS row, with the
    same effective AdaptConfig (a changed default of the code is a changed row), else None."""
    if not path.is_file():
        return None
    row = json.loads(path.read_text())
    key = json.loads(json.dumps(_row_key(cfg, name)))   # as saved: tuples are lists in JSON
    if row.get("row_key") != key:
        return None
    if overrides is not None and row.get("adapt_config") != json.loads(json.dumps(row_config(cfg, overrides).to_dict())):
        return None
    return row


def ate_only(cfg: CompareConfig, sequences, out_dir: Path) -> list[dict]:
    """ATE (and tracking speed, reliable-frame share) of pose sources on the adapt scenes, without adapting.
    Data-parallel: each rank tracks its share of the scenes (seconds_here: until the last rank is done)."""
    from adapt.mvss.poses import TrackedPairPoses

    out = []
    for name in cfg.ate_poses:
        try:
            prov = TrackedPairPoses(name)
        except ConfigError as exc:
            log.warning("ATE table: %s", exc)
            continue

        def track(i: int):
            prov.prepare(i, sequences[i], out_dir / "trajectories")
            return prov.trajectories[i]

        t0 = time.perf_counter()
        prov.trajectories = dict(enumerate(distributed.map_sequences(track, [len(s) for s in sequences])))
        secs = time.perf_counter() - t0
        ms = [float(np.mean(t.ms_per_frame)) for t in prov.trajectories.values() if len(t.ms_per_frame)]
        out.append({"pose": name, "ate_m": mean_ate(prov.trajectories, sequences),
                    "reliable_share": float(np.mean([t.valid.mean() for t in prov.trajectories.values()])),
                    "ms_per_frame": float(np.mean(ms)) if ms else None, "seconds_here": secs})
        log.info("ATE table: %s %.2f cm", name, 100 * (out[-1]["ate_m"] or float("nan")))
    return out


def _row_key(cfg: CompareConfig, name: str) -> dict:
    """What a finished row depends on: a row stays valid when only the list of rows changes
    (and only the supervised row depends on the supervised checkpoint)."""
    d = cfg.to_dict()
    for k in ("poses", "gaps", "no_dense", "paper_row", "default_pose", "overlays", "ate_poses", "ate_sweep", "repeats"):
        d.pop(k)
    pose = name[len("mvss-"):].split("-")[0] if name.startswith("mvss-") else None
    d["pose_options"] = d["pose_options"].get(pose, {}) if pose else {}
    if name != "supervised":
        d.pop("supervised_weights")
        d.pop("supervised_steps")
    d.pop("in_memory_scenes")  # how the scenes are held, not what they are
    d["weights_sha256"] = _weights_digests(cfg, name, d["pose_options"])
    if name != f"mvss-{cfg.default_pose}":
        d.pop("curve")
    return d


def _weights_digests(cfg: CompareConfig, name: str, pose_options: dict) -> dict:
    """SHA-256 of the checkpoints a row starts from, so that a row made with other weights behind the same
    path (a retrained shipped checkpoint) is not reused: the supervised checkpoint for the supervised row
    (the pretrained one when it is fine-tuned instead), the pretrained one for the others, and a pose
    network's weights given in the row's pose options."""
    from mvss_geo.run_manifest import file_digest

    sup = Path(cfg.supervised_weights or supervised_weights(cfg.domain))
    start = sup if name == "supervised" and sup.is_file() else Path(cfg.weights or DEFAULT_WEIGHTS)
    out = {"segmenter": file_digest(start)}
    if isinstance(pose_options.get("weights"), str):
        out["pose"] = file_digest(pose_options["weights"])
    return out


def curve_milestones(cfg: CompareConfig, acfg: AdaptConfig, lengths: list[int]) -> list[tuple[int, int]]:
    """(scenes, steps done) at which the learning curve is measured, before the end of the run: after the
    share k / N of the steps for k in `cfg.curve` (N adapt scenes), i.e. as many pairs as k scenes hold."""
    plan = PairSchedule(all_pairs(lengths, acfg.gap, acfg.stride, acfg.max_pairs_per_sequence), acfg.schedule,
                        acfg.pairs_per_step, acfg.epochs, acfg.steps, acfg.seed)
    out = []
    for k in sorted(set(cfg.curve)):
        if not 0 < k < len(lengths):
            continue
        n = round(len(plan) * k / len(lengths))
        if 0 < n < len(plan) and all(n != m for _, m in out):
            out.append((k, n))
    return out


def _adapt_with_curve(name, seg, acfg: AdaptConfig, cfg: CompareConfig, adapt_seqs, held_seqs, run_dir: Path,
                      trajectory_dir: Path, progress: bool, device: str = "cpu"):
    """One adaptation pass, stopped at each milestone of `cfg.curve` to score the held-out scenes.

    Each stop leaves a checkpoint (adapt() writes one when a call ends), so the pass resumes and
    continues exactly where it stopped; points already measured are read back from curve.json.
    """
    curve_path = run_dir / "curve.json"
    meta = {"command": "mvss compare", "row": name}
    ckpt = run_dir / CHECKPOINT

    def read_state() -> tuple[list, int]:
        points = json.loads(curve_path.read_text()) if curve_path.is_file() else []
        return points, int((read_checkpoint(ckpt).get("training") or {}).get("step", 0)) if ckpt.is_file() else 0

    points, done = distributed.from_writer(read_state)
    for k, n in curve_milestones(cfg, acfg, [len(s) for s in adapt_seqs]):
        if any(p["steps"] == n for p in points):
            continue
        if done > n:
            raise ConfigError(f"mvss compare: {ckpt} is past the curve point at {n} steps ({done} done) but "
                              f"{curve_path} has no such point; delete {run_dir} to rerun the row")
        done = adapt(adapt_seqs, seg, acfg, out_dir=run_dir, resume=True, progress=progress, stop_after=n - done,
                     meta=meta, trajectory_dir=trajectory_dir, device=device).steps
        h = summarize(distributed.evaluate(seg, held_seqs, cfg.eval_every, cfg.eval_max_frames))
        points.append({"scenes": k, "steps": n, "heldout_scenes": h})
        distributed.on_writer(lambda: atomic_write_json(curve_path, points))
        log.info("row %s: after %d scenes' share (%d steps) held-out Overlap F %.1f, Boundary F %.1f", name, k, n,
                 h["overlap_f"], h["boundary_f"])
    res = adapt(adapt_seqs, seg, acfg, out_dir=run_dir, resume=True, progress=progress, meta=meta,
                trajectory_dir=trajectory_dir, device=device)
    return res, points


def finetune_supervised(weights: str, sequences, steps: int, out: Path) -> Path:
    """Stand-in upper bound when no supervised checkpoint exists: the pretrained network trained
    `steps` more steps with labels (UCN losses, adapt.train_seg) on every 2nd frame of `sequences`."""
    from adapt.train_seg import SegSamples, TrainConfig, train_segmentation

    if Path(out).is_file():
        return Path(out)
    seg = load_segmenter(weights)
    samples = SegSamples.from_frames([s[i] for s in sequences for i in range(0, len(s), 2)], seg.size)
    train_segmentation(seg.network, samples, TrainConfig(steps=steps), out=out, clustering=seg.clustering,
                       meta={"kind": "supervised fine-tune (mvss compare)", "from": weights}, progress=False)
    return Path(out)


def _run_row(name, overrides, cfg: CompareConfig, weights: str, adapt_seqs, held_seqs, out_dir: Path,
             progress: bool, device: str = "cpu") -> dict:
    seg = load_segmenter(weights).to(device)
    row: dict = {"name": name, "weights": weights}
    before = None
    if cfg.overlays and overrides is not None:
        from adapt.mvss.report import overlay_indices

        before = distributed.on_writer(
            lambda: seg.segment_batch([held_seqs[0][i] for i in overlay_indices(held_seqs[0], cfg.overlays)]))
    if overrides is not None:
        acfg = row_config(cfg, overrides)
        log.info("row %s: adapting over %d scenes", name, len(adapt_seqs))
        if cfg.curve and name == f"mvss-{cfg.default_pose}":
            res, curve = _adapt_with_curve(name, seg, acfg, cfg, adapt_seqs, held_seqs, out_dir / "runs" / name,
                                           out_dir / "trajectories", progress, device)
        else:
            res, curve = adapt(adapt_seqs, seg, acfg, out_dir=out_dir / "runs" / name, resume=True, progress=progress,
                               meta={"command": "mvss compare", "row": name},
                               trajectory_dir=out_dir / "trajectories", device=device), None
        row["adapt_config"] = acfg.to_dict()
        row["run"] = res.as_dict()
        if acfg.pose == "sfm":
            from adapt.mvss.sfm import track_all

            tracked = distributed.map_sequences(lambda i: track_all(res, [adapt_seqs[i]])[0],
                                                [len(s) for s in adapt_seqs])
            row["ate_m"] = mean_ate(dict(enumerate(tracked)), adapt_seqs)
        else:  # ground truth: 0, or the sweep's perturbed trajectory's own ATE
            row["ate_m"] = mean_ate(res.trajectories, adapt_seqs)
    t0 = time.perf_counter()
    row["adapted_scenes"] = summarize(distributed.evaluate(seg, adapt_seqs, cfg.eval_every, cfg.eval_max_frames))
    row["heldout_scenes"] = summarize(distributed.evaluate(seg, held_seqs, cfg.eval_every, cfg.eval_max_frames))
    row["eval_seconds"] = time.perf_counter() - t0
    if overrides is not None and curve is not None:
        row["curve"] = curve + [{"scenes": len(adapt_seqs), "steps": row["run"]["steps"],
                                 "heldout_scenes": row["heldout_scenes"]}]
    if cfg.overlays:
        from adapt.mvss.report import write_overlays

        row["overlays"] = distributed.from_writer(
            lambda: write_overlays(seg, held_seqs[0], out_dir / "overlays" / name, cfg.overlays, before))
    log.info("row %s: held-out Overlap F %.1f, Boundary F %.1f", name, row["heldout_scenes"]["overlap_f"],
             row["heldout_scenes"]["boundary_f"])
    return row


def repeat_rows(rows: list[dict], cfg: CompareConfig) -> list[dict]:
    """The default MVSS row and its repeats with other adaptation seeds (`CompareConfig.repeats`)."""
    from adapt.mvss.report import is_repeat_row

    name = f"mvss-{cfg.default_pose}"
    return [r for r in rows if r["name"] == name or is_repeat_row(r["name"], name)]


def targets(rows: list[dict], cfg: CompareConfig) -> dict:
    """The targets per split: Overlap-F gap recovered, Overlap / Boundary F change against the pretrained
    network, the default pose source against ground-truth poses. With repeats, of the repeats' mean
    Overlap / Boundary F, with the lowest and highest gap recovered of a single repeat."""
    by = {r["name"]: r for r in rows}
    out: dict = {}
    pre, sup = by.get("pretrained"), by.get("supervised")
    reps, gt = repeat_rows(rows, cfg), by.get("mvss-gt")
    for split in ("heldout_scenes", "adapted_scenes"):
        t: dict = {}
        if reps:
            of = [r[split]["overlap_f"] for r in reps]
            bf = [r[split]["boundary_f"] for r in reps]
            t["repeats"] = len(reps)
            if len(reps) > 1:
                t["overlap_f_mean"], t["boundary_f_mean"] = float(np.mean(of)), float(np.mean(bf))
        if pre and sup and reps:
            gap = sup[split]["overlap_f"] - pre[split]["overlap_f"]
            share = [(f - pre[split]["overlap_f"]) / gap if gap > 0 else None for f in of]
            t["overlap_f_gap_recovered"] = (float(np.mean(of)) - pre[split]["overlap_f"]) / gap if gap > 0 else None
            if len(reps) > 1 and gap > 0:
                t["overlap_f_gap_recovered_range"] = [min(share), max(share)]
            bgap = sup[split]["boundary_f"] - pre[split]["boundary_f"]
            t["boundary_f_gap_recovered"] = (float(np.mean(bf)) - pre[split]["boundary_f"]) / bgap if bgap > 0 else None
        if pre and reps:
            t["boundary_f_change"] = float(np.mean(bf)) - pre[split]["boundary_f"]
            t["overlap_f_change"] = float(np.mean(of)) - pre[split]["overlap_f"]
        if reps and gt:
            t["geometric_minus_gt_overlap_f"] = reps[0][split]["overlap_f"] - gt[split]["overlap_f"]
        out[split] = t
    mv = reps[0] if reps else None
    if mv:
        out["pairs_per_second"] = mv["run"]["pairs_per_second"]
        out["peak_rss_mb"] = mv["run"]["peak_rss_mb"]
        out["seconds_by_stage"] = mv["run"]["seconds_by_stage"]
    return out
