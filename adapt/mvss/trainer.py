"""The MVSS online adaptation pass (paper Fig. 2, section III).

One step, for the pair (r, t = r + gap) of a sequence:
  1. pose        T_t_r from the pose provider; a pair that fails its check is skipped (counted);
  2. forward     embeddings of both views (one batch of 2, with gradient);
  3. clustering  pseudo-labels: mean shift of the (detached) embeddings of each view (or of an EMA
                 "mean teacher" copy of the network, `ema_teacher`), optionally cleaned with the
                 table plane (`table_prior`, `background_ignore_above_m`);
  4. association reprojection + IoU + Hungarian (mvss_geo.association): pairs, ignore masks;
  5. losses      10 L_intra + 0.3 L_mvss + 0.3 L_dense (+ 10 L_pose for sfm), each switchable off,
                 (+ w_intra_background * L_intra on the background alone, scaled down for views that
                 are mostly not table, `background_intra_full_share`; not in the paper);
  6. step        Adam (then the teacher update, if any).

The pseudo-labels come from the same forward pass as the trained embeddings:
the network is kept in eval mode during adaptation (GroupNorm in the small
network does not care; BatchNorm in "ucn" keeps its running statistics, as a
batch of two would ruin them), so a separate no-grad pass would give exactly the
same embeddings at twice the cost (with `ema_teacher` the pseudo-labels come from the teacher's
own no-grad pass).

Determinism: every random draw (clustering seeds, loss pixel samples) is seeded
from (config.seed, step), so a run resumed from a checkpoint repeats the
uninterrupted run exactly.
"""
from __future__ import annotations

import contextlib
import copy
import json
import logging
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np
import torch

from adapt.checkpoint import read_checkpoint, save_checkpoint
from adapt.clustering import mean_shift_cluster
from adapt.losses import inter_cluster_loss, intra_cluster_loss
from adapt.mvss.config import AdaptConfig
from adapt.mvss.losses import dense_loss, mvss_loss
from adapt.mvss.pairs import FramePair, schedule
from adapt.mvss.poses import PairPoses, build_pair_poses
from adapt.preprocess import frame_to_tensors
from adapt.segmenter import Segmenter
from mvss_geo.association import associate
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDSequence
from mvss_geo.io_utils import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

STAGES = ("pose", "forward", "clustering", "association", "losses", "step")
CHECKPOINT = "checkpoint.pt"
#: pairs over which the pseudo-label object count is averaged (start, and running), and the share of the
#: start's count below which a collapse is reported
OBJECTS_WINDOW = 100  # about two 54-pair scenes: one scene with few objects is not a collapse
COLLAPSE_RATIO = 0.5
RUN_LOG = "log.jsonl"


@dataclass
class AdaptResult:
    """Summary of a pass. `seconds` is per stage; `pairs_per_second` counts every scheduled pair."""

    steps: int = 0
    trained: int = 0
    skipped_pose: int = 0
    skipped_no_match: int = 0
    matched_total: int = 0
    objects_early_sum: float = 0.0   # pseudo-label objects per view over the first OBJECTS_WINDOW associated pairs
    objects_early_n: int = 0
    objects_recent: float = 0.0      # running mean over about the last OBJECTS_WINDOW pairs
    collapse_warned: bool = False
    seconds: dict = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    wall_seconds: float = 0.0
    peak_rss_mb: float = 0.0
    out_dir: Optional[Path] = None
    trajectories: dict = field(default_factory=dict)
    poses: Optional[PairPoses] = None

    @property
    def pairs_per_second(self) -> float:
        return self.steps / self.wall_seconds if self.wall_seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        return {
            "steps": self.steps, "trained": self.trained, "skipped_pose": self.skipped_pose,
            "skipped_no_match": self.skipped_no_match, "matched_total": self.matched_total,
            "mean_matched": self.matched_total / self.trained if self.trained else 0.0,
            "objects_per_view_early": self.objects_early_sum / self.objects_early_n if self.objects_early_n else None,
            "objects_per_view_recent": self.objects_recent if self.objects_early_n else None,
            "collapse_warned": self.collapse_warned,
            "seconds_by_stage": self.seconds, "wall_seconds": self.wall_seconds,
            "pairs_per_second": self.pairs_per_second, "peak_rss_mb": self.peak_rss_mb,
            "out_dir": str(self.out_dir) if self.out_dir else None,
        }


class _Timer:
    def __init__(self, totals: dict) -> None:
        self.totals = totals
        self.step: dict = {}

    @contextlib.contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.totals[stage] = self.totals.get(stage, 0.0) + dt
            self.step[stage] = self.step.get(stage, 0.0) + dt


def peak_rss_mb() -> float:
    """Peak resident memory of this process (ru_maxrss, kilobytes on Linux) in MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class MVSSTrainer:
    """Holds the network, optimiser and pose provider of one adaptation run; `train_pair` is one step."""

    def __init__(self, segmenter: Segmenter, config: AdaptConfig, poses: Optional[PairPoses] = None) -> None:
        self.segmenter = segmenter
        self.network = segmenter.network
        self.config = config
        self.size = tuple(config.size) if config.size is not None else segmenter.size
        self.poses = poses if poses is not None else build_pair_poses(
            config.pose, config.pose_check, config.pose_options)
        if hasattr(self.poses, "max_translation_m"):
            self.poses.max_translation_m = config.fb_max_translation_m
            self.poses.max_rotation_rad = config.fb_max_rotation_rad
        groups = [{"params": [p for p in self.network.parameters() if p.requires_grad], "lr": config.lr}]
        pose_params = list(self.poses.parameters())
        if pose_params:
            groups.append({"params": pose_params, "lr": config.pose_lr or config.lr})
        self.optimizer = torch.optim.Adam(groups, lr=config.lr, betas=tuple(config.betas),
                                          weight_decay=config.weight_decay)
        self.network.eval()  # see the module docstring
        self.teacher = None
        if config.ema_teacher > 0:
            self.teacher = copy.deepcopy(self.network).eval()
            for p in self.teacher.parameters():
                p.requires_grad_(False)
        self.step_index = 0
        self.result = AdaptResult()

    # ------------------------------------------------------------ one step
    def _seed(self, *extra: int) -> int:
        s = self.config.seed * 1_000_003 + self.step_index
        for e in extra:
            s = s * 31 + e
        return s % (2**63 - 1)

    def train_pair(self, pair: FramePair, sequence: RGBDSequence, frames: tuple, tensors: tuple) -> dict:
        """One MVSS step on (frame_r, frame_t) with their network tensors; returns the log record."""
        cfg = self.config
        timer = _Timer(self.result.seconds)
        rec = {"step": self.step_index, "sequence": pair.sequence, "r": pair.r, "t": pair.t}
        frame_r, frame_t = frames
        x_r, x_t = tensors
        with timer("pose"):
            pp = self.poses.pair(pair.sequence, sequence, pair.r, pair.t, frame_r, frame_t)
        rec["pose_valid"] = bool(pp.valid)
        losses: dict[str, float] = {}
        total = None
        pose_l = None
        if cfg.w_pose > 0 and self.poses.parameters():
            with timer("losses"):
                pose_l = self.poses.pose_loss(frame_r, frame_t)
        if not pp.valid:
            self.result.skipped_pose += 1
            rec["skipped"] = f"pose: {pp.reason}"
            if pose_l is not None:
                total = cfg.w_pose * pose_l
                losses["pose"] = float(pose_l.detach())
        else:
            with timer("forward"):
                rgb, xyz = torch.stack([x_r["rgb"], x_t["rgb"]]), torch.stack([x_r["xyz"], x_t["xyz"]])
                emb = self.network(rgb, xyz)
                if self.teacher is not None:
                    with torch.no_grad():
                        emb_pl = self.teacher(rgb, xyz)
                else:
                    emb_pl = emb
            with timer("clustering"):
                if cfg.pseudo_labels == "oracle":
                    if any("labels" not in x for x in (x_r, x_t)):
                        raise ConfigError(f"pseudo_labels 'oracle' needs ground-truth labels; frames "
                                          f"{frame_r.name!r}/{frame_t.name!r} have none")
                    lab = [x["labels"].numpy() for x in (x_r, x_t)]
                elif cfg.pseudo_labels == "geometric":
                    from adapt.mvss.pseudo import geometric_pseudo_labels

                    lab = [geometric_pseudo_labels(x["xyz"][2].numpy(), x["K"], seed=self._seed(i) % 2**31)
                           for i, x in enumerate((x_r, x_t))]
                else:
                    opts = {**self.segmenter.clustering.to_dict(), **cfg.pseudo_label_clustering}
                    opts.pop("seed", None)
                    lab = [mean_shift_cluster(emb_pl[i].detach(), x["valid"], seed=self._seed(i), **opts).numpy()
                           for i, x in enumerate((x_r, x_t))]
                # the dominant plane of each view, fitted once for the table prior and the background weight
                heights = None
                if cfg.table_prior or cfg.background_ignore_above_m > 0 or (
                        cfg.w_intra_background > 0 and cfg.background_intra_full_share > 0):
                    from adapt.mvss.pseudo import plane_height

                    heights = [plane_height(x["xyz"][2].numpy(), x["K"], seed=self._seed(i) % 2**31)
                               for i, x in enumerate((x_r, x_t))]
                if cfg.table_prior or cfg.background_ignore_above_m > 0:
                    from adapt.mvss.pseudo import table_prior

                    lab = [table_prior(lb, x["xyz"][2].numpy(), x["K"], objects_to_background=cfg.table_prior,
                                       ignore_background_above_m=cfg.background_ignore_above_m,
                                       ignore_both_sides=cfg.background_ignore_both_sides, height=h)
                           if h is not None else lb
                           for lb, x, h in zip(lab, (x_r, x_t), heights)]
            with timer("association"):
                depth_r, depth_t = x_r["xyz"][2].numpy(), x_t["xyz"][2].numpy()
                assoc = associate(lab[0], lab[1], depth_r, depth_t, x_r["K"], pp.T_t_r,
                                  iou_threshold=cfg.iou_threshold, direction=cfg.iou_direction)
            rec.update(objects_r=int(len(assoc.ids_r)), objects_t=int(len(assoc.ids_t)), matched=assoc.n_matched)
            self._watch_objects(0.5 * (len(assoc.ids_r) + len(assoc.ids_t)))
            if assoc.n_matched == 0:
                self.result.skipped_no_match += 1
                rec["skipped"] = "no matched objects"
                if pose_l is not None:
                    total = cfg.w_pose * pose_l
                    losses["pose"] = float(pose_l.detach())
            else:
                with timer("losses"):
                    bg_scale = 1.0
                    if cfg.w_intra_background > 0 and cfg.background_intra_full_share > 0:
                        from adapt.mvss.pseudo import plane_share

                        share = np.mean([plane_share(h) for h in heights])
                        bg_scale = min(1.0, float(share) / cfg.background_intra_full_share)
                        rec["plane_share"] = round(float(share), 4)
                    total, losses = self._losses(emb, assoc, pose_l, bg_scale)
                self.result.trained += 1
                self.result.matched_total += assoc.n_matched
        if total is not None and total.requires_grad:
            with timer("step"):
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                self.optimizer.step()
                if self.teacher is not None:
                    self._update_teacher()
        rec["losses"] = losses
        rec["total"] = float(total.detach()) if total is not None else None
        rec["skipped_pose_so_far"] = self.result.skipped_pose
        rec["seconds"] = {k: round(v, 4) for k, v in timer.step.items()}
        self.step_index += 1
        self.result.steps += 1
        return rec

    def _watch_objects(self, n: float) -> None:
        """Warn (once) when the pseudo-labels hold far fewer objects than at the start: the self-training
        collapse of long passes (docs/adaptation.md, "Long passes"), which lowers F while the loss falls."""
        r = self.result
        if r.objects_early_n < OBJECTS_WINDOW:
            r.objects_early_sum += n
            r.objects_early_n += 1
            r.objects_recent = r.objects_early_sum / r.objects_early_n
            return
        r.objects_recent += (n - r.objects_recent) / OBJECTS_WINDOW
        early = r.objects_early_sum / r.objects_early_n
        if not r.collapse_warned and early > 0 and r.objects_recent < COLLAPSE_RATIO * early:
            r.collapse_warned = True
            log.warning("adapt: step %d: the pseudo-labels now hold %.1f objects per view against %.1f over the first "
                        "%d pairs; the network may be collapsing (merging objects). Consider ema_teacher=1 (a "
                        "frozen teacher) for long passes (docs/adaptation.md)", self.step_index, r.objects_recent,
                        early, OBJECTS_WINDOW)

    @torch.no_grad()
    def _update_teacher(self) -> None:
        """teacher <- m * teacher + (1 - m) * network, parameters and buffers (mean teacher)."""
        m = self.config.ema_teacher
        if m >= 1.0:  # frozen teacher
            return
        for t, s in zip(self.teacher.state_dict().values(), self.network.state_dict().values()):
            if t.dtype.is_floating_point:
                t.mul_(m).add_(s.detach(), alpha=1.0 - m)
            else:
                t.copy_(s)

    def _losses(self, emb: torch.Tensor, assoc, pose_l, bg_scale: float = 1.0) -> tuple[torch.Tensor, dict]:
        cfg = self.config
        lab_r = torch.from_numpy(assoc.labels_r).long()
        lab_t = torch.from_numpy(assoc.labels_t).long()
        gen = torch.Generator().manual_seed(self._seed(7))
        terms: dict[str, tuple[float, torch.Tensor]] = {}
        if cfg.w_intra > 0:
            terms["intra"] = (cfg.w_intra, intra_cluster_loss(emb, torch.stack([lab_r, lab_t]), cfg.intra_alpha,
                                                              cfg.intra_pixels, generator=gen))
        if cfg.w_intra_background > 0:
            bg_only = torch.stack([torch.where(lab_r > 0, -1, lab_r), torch.where(lab_t > 0, -1, lab_t)])
            terms["intra_bg"] = (cfg.w_intra_background * bg_scale, intra_cluster_loss(emb, bg_only, cfg.intra_alpha,
                                                                             cfg.intra_pixels, generator=gen))
        if cfg.w_inter > 0:
            terms["inter"] = (cfg.w_inter, inter_cluster_loss(emb, torch.stack([lab_r, lab_t]), cfg.inter_delta,
                                                              cfg.intra_pixels, generator=gen))
        if cfg.w_mvss > 0:
            terms["mvss"] = (cfg.w_mvss, mvss_loss(emb[0], emb[1], lab_r, lab_t, cfg.tau, cfg.mvss_background_pair))
        if cfg.w_dense > 0:
            terms["dense"] = (cfg.w_dense, dense_loss(emb[0], emb[1], lab_r, lab_t, cfg.tau, cfg.dense_anchors,
                                                      cfg.dense_negatives, cfg.dense_hard_threshold, gen,
                                                      cfg.dense_per_anchor_negatives,
                                                      cfg.dense_background_anchors))
        if pose_l is not None:
            terms["pose"] = (cfg.w_pose, pose_l)
        if not terms:
            raise ConfigError("adapt: every loss weight is 0, nothing to train")
        total = sum(w * l for w, l in terms.values())
        return total, {k: float(l.detach()) for k, (_, l) in terms.items()}

    # -------------------------------------------------------- resume state
    def training_state(self, done: bool = False) -> dict:
        r = self.result
        return {
            "step": self.step_index, "done": done, "optimizer": self.optimizer.state_dict(),
            "poses": self.poses.state_dict(), "config": self.config.to_dict(),
            "teacher": self.teacher.state_dict() if self.teacher is not None else None,
            "counters": {"steps": r.steps, "trained": r.trained, "skipped_pose": r.skipped_pose,
                         "skipped_no_match": r.skipped_no_match, "matched_total": r.matched_total,
                         "objects_early_sum": r.objects_early_sum, "objects_early_n": r.objects_early_n,
                         "objects_recent": r.objects_recent, "collapse_warned": r.collapse_warned,
                         "seconds": dict(r.seconds), "wall_seconds": r.wall_seconds},
        }

    def load_training_state(self, state: dict) -> None:
        mine, theirs = self.config.to_dict(), dict(state.get("config") or {})
        diff = sorted(k for k in mine if k != "checkpoint_every" and mine.get(k) != theirs.get(k))
        if diff:
            raise ConfigError(f"adapt: cannot resume, the checkpoint was made with other options: "
                              f"{ {k: (theirs.get(k), mine.get(k)) for k in diff} } (checkpoint, now)")
        self.optimizer.load_state_dict(state["optimizer"])
        self.poses.load_state_dict(state.get("poses") or {})
        if self.teacher is not None:
            self.teacher.load_state_dict(state["teacher"])
        self.step_index = int(state["step"])
        for k, v in (state.get("counters") or {}).items():
            setattr(self.result, k, v)


# ------------------------------------------------------------------ the pass
def adapt(
    sequences: Sequence[RGBDSequence],
    segmenter: Segmenter,
    config: Optional[AdaptConfig] = None,
    out_dir: Optional[Path] = None,
    resume: bool = True,
    progress: bool = False,
    stop_after: Optional[int] = None,
    meta: Optional[dict] = None,
    trajectory_dir: Optional[Path] = None,
) -> AdaptResult:
    """Adapt `segmenter` (its network is trained in place) by one online MVSS pass over `sequences`.

    Args:
        out_dir: where the run log (log.jsonl), config.json, trajectories, checkpoint.pt
            (every `config.checkpoint_every` steps and at the end; loadable with
            `adapt.checkpoint.load_segmenter`) and summary.json go. None: nothing is written.
        resume: continue from out_dir/checkpoint.pt when it exists (same options required).
        stop_after: stop after this many steps of this call (tests of interruption).
        trajectory_dir: where tracked trajectories are cached (default: out_dir); runs on the same
            sequences with the same pose source can share it.
    Returns:
        AdaptResult with counts, time by stage and peak memory.
    """
    config = config or AdaptConfig()
    trainer = MVSSTrainer(segmenter, config)
    plan = schedule([len(s) for s in sequences], config.gap, config.stride, config.max_pairs_per_sequence,
                    config.order)
    if not plan:
        raise ConfigError(f"adapt: no frame pair with gap {config.gap} in sequences of lengths "
                          f"{[len(s) for s in sequences]}")
    out_dir = Path(out_dir) if out_dir is not None else None
    ckpt_path = out_dir / CHECKPOINT if out_dir else None
    log_path = out_dir / RUN_LOG if out_dir else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out_dir / "config.json", config.to_dict())
        if resume and ckpt_path.is_file():
            ckpt = read_checkpoint(ckpt_path)
            if ckpt.get("training"):
                segmenter.network.load_state_dict(ckpt["state_dict"])
                trainer.load_training_state(ckpt["training"])
                log.info("resuming %s at step %d of %d", ckpt_path, trainer.step_index, len(plan))
        _truncate_log(log_path, trainer.step_index)

    def save(done: bool) -> None:
        if ckpt_path is None:
            return
        # a resumed run's speed counts every call's time, as its step counters do
        trainer.result.wall_seconds = wall_before + time.perf_counter() - t_start
        save_checkpoint(ckpt_path, segmenter.network, segmenter.size, segmenter.clustering,
                        training=trainer.training_state(done), meta={**(meta or {}), "kind": "mvss-adapted"})

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(plan), initial=trainer.step_index, desc="adapt", unit="pair")
    t_start = time.perf_counter()
    wall_before = trainer.result.wall_seconds
    cache: dict[tuple[int, int], tuple] = {}
    prepared: set[int] = set()
    # a resumed pass also reports the trajectories of the scenes finished before it (tracked ones come from
    # the cache; sfm's one-time pretraining is in its restored state)
    for i in sorted({p.sequence for p in plan[:trainer.step_index]}):
        with _Timer(trainer.result.seconds)("pose"):
            trainer.poses.prepare(i, sequences[i], trajectory_dir or out_dir)
        prepared.add(i)
    done_here = 0
    for pair in plan[trainer.step_index:]:
        if stop_after is not None and done_here >= stop_after:
            break
        seq = sequences[pair.sequence]
        if pair.sequence not in prepared:
            with _Timer(trainer.result.seconds)("pose"):
                trainer.poses.prepare(pair.sequence, seq, trajectory_dir or out_dir)
            prepared.add(pair.sequence)
        for k in [k for k in cache if k[0] != pair.sequence or k[1] < pair.r]:
            del cache[k]
        items = []
        for i in (pair.r, pair.t):
            if (pair.sequence, i) not in cache:
                frame = seq[i]
                cache[(pair.sequence, i)] = (frame, frame_to_tensors(frame, trainer.size))
            items.append(cache[(pair.sequence, i)])
        rec = trainer.train_pair(pair, seq, (items[0][0], items[1][0]), (items[0][1], items[1][1]))
        done_here += 1
        if log_path is not None:
            with open(log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(rec) + "\n")
        if bar is not None:
            bar.set_postfix(loss=f"{rec['total']:.3f}" if rec["total"] is not None else "-",
                            matched=rec.get("matched", "-"), skipped=trainer.result.skipped_pose)
            bar.update(1)
        every = config.checkpoint_every
        if every and trainer.step_index % every == 0 and trainer.step_index < len(plan):
            save(False)
    if bar is not None:
        bar.close()
    finished = trainer.step_index >= len(plan)
    save(finished)
    res = trainer.result
    res.wall_seconds = wall_before + time.perf_counter() - t_start
    res.peak_rss_mb = peak_rss_mb()
    res.out_dir = out_dir
    res.trajectories = dict(trainer.poses.trajectories)
    res.poses = trainer.poses
    if out_dir is not None:
        atomic_write_json(out_dir / "summary.json", {**res.as_dict(), "finished": finished,
                                                     "pairs_scheduled": len(plan)})
    return res


def _truncate_log(path: Path, step: int) -> None:
    """Keep only the records of steps before `step` (a resumed run rewrites what came after)."""
    if not path.is_file():
        return
    keep = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and json.loads(ln)["step"] < step]
    atomic_write_text(path, "".join(ln + "\n" for ln in keep))


def read_log(path: Path) -> list[dict]:
    """The records of a run log."""
    return [json.loads(ln) for ln in Path(path).read_text(encoding="utf-8").splitlines() if ln.strip()]
