"""The MVSS adaptation (paper Fig. 2, section III) with a shuffled mini-batch recipe.

Before the first step every sequence is prepared once: the pose source tracks it, each frame becomes
a network-size view (colour, points, valid depth, the dominant plane's height map), and the
pseudo-labels that do not depend on the network being trained are computed (a frozen teacher's
clusters, the geometric segments, or both fused over the whole video in 3D: `adapt.mvss.pseudo_labels`).

One optimiser step takes `pairs_per_step` frame pairs (r, t = r + gap) from the schedule
(`adapt.mvss.pairs`), and for each pair whose pose is valid:
  1. forward      embeddings of every view of the step in one batch (with gradient);
  2. pseudo-labels from the cache, or the current network's / an EMA teacher's clusters;
  3. association  reprojection + IoU + Hungarian (mvss_geo.association): object pairs, ignore masks;
  4. losses       10 L_intra + 0.3 L_mvss + 0.3 L_dense (+ 10 L_pose for sfm) (+ L_intra on the
                  background alone, scaled down for views that are mostly not table), averaged over pairs;
then one Adam step at the step's learning rate (linear warm-up, cosine decay) and the teacher update.

The network runs in training mode for the loss pass (as the published code; the small network has
GroupNorm only, so its output does not depend on the mode; BatchNorm in "ucn" then uses the statistics
of the step's 2 x pairs_per_step images). Teachers and evaluation run in eval mode.

Determinism: every random draw (pair order, clustering seeds, loss pixel samples) is seeded from
(config.seed, step) or (config.seed, frame), so a run resumed from a checkpoint repeats the
uninterrupted run exactly.
"""
from __future__ import annotations

import contextlib
import copy
import json
import logging
import math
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
from adapt.mvss import distributed
from adapt.mvss.config import AdaptConfig
from adapt.mvss.losses import dense_loss, mvss_loss
from adapt.mvss.pairs import FramePair, PairSchedule, all_pairs
from adapt.mvss.poses import PairPoses, build_pair_poses
from adapt.mvss.pseudo import plane_share
from adapt.mvss.views import View, prepare_views
from adapt.segmenter import ClusterOptions, Segmenter
from mvss_geo.association import associate
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.frame import RGBDSequence
from mvss_geo.io_utils import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

STAGES = ("prepare", "pose", "forward", "pseudo_labels", "association", "losses", "step")
CHECKPOINT = "checkpoint.pt"
RUN_LOG = "log.jsonl"
#: pairs over which the pseudo-label object count is averaged (start, and running), and the share of the
#: start's count below which a collapse is reported
#: views (spread over the video) the clustering options are tuned on after training
TUNE_VIEWS = 64
OBJECTS_WINDOW = 100
COLLAPSE_RATIO = 0.5


class NothingTrainedError(DataError):
    """An adaptation in which no pair could be trained (no valid pose, no matched object, no depth)."""


@dataclass
class AdaptResult:
    """Summary of a run. `seconds` is per stage; `pairs_per_second` counts every scheduled pair."""

    steps: int = 0
    pairs: int = 0
    trained: int = 0
    skipped_pose: int = 0
    skipped_no_match: int = 0
    matched_total: int = 0
    objects_early_sum: float = 0.0
    objects_early_n: int = 0
    objects_recent: float = 0.0
    collapse_warned: bool = False
    seconds: dict = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    wall_seconds: float = 0.0
    peak_rss_mb: float = 0.0
    out_dir: Optional[Path] = None
    trajectories: dict = field(default_factory=dict)
    poses: Optional[PairPoses] = None
    clustering: Optional[dict] = None           # the tuned mean-shift options (tune_clustering), else None
    clustering_agreement: Optional[float] = None  # their mean Overlap F against the pseudo-labels
    finished: bool = False                      # the whole schedule ran (not stopped by `stop_after`)
    fit_passes: int = 1                         # passes of the schedule run (`AdaptConfig.fit_passes`)

    @property
    def pairs_per_second(self) -> float:
        return self.pairs / self.wall_seconds if self.wall_seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        return {
            "steps": self.steps, "pairs": self.pairs, "trained": self.trained, "skipped_pose": self.skipped_pose,
            "skipped_no_match": self.skipped_no_match, "matched_total": self.matched_total,
            "mean_matched": self.matched_total / self.trained if self.trained else 0.0,
            "objects_per_view_early": self.objects_early_sum / self.objects_early_n if self.objects_early_n else None,
            "objects_per_view_recent": self.objects_recent if self.objects_early_n else None,
            "collapse_warned": self.collapse_warned,
            "seconds_by_stage": self.seconds, "wall_seconds": self.wall_seconds,
            "pairs_per_second": self.pairs_per_second, "peak_rss_mb": self.peak_rss_mb,
            "out_dir": str(self.out_dir) if self.out_dir else None,
            "clustering": self.clustering, "clustering_agreement": self.clustering_agreement,
            "fit_passes": self.fit_passes,
        }

    _COUNTERS = ("steps", "pairs", "trained", "skipped_pose", "skipped_no_match", "matched_total",
                 "objects_early_sum", "objects_early_n", "objects_recent", "collapse_warned", "wall_seconds")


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


def learning_rate(config: AdaptConfig, step: int, n_steps: int) -> float:
    """Linear warm-up over `warmup_steps`, then cosine decay from lr to lr * lr_final_fraction."""
    if config.warmup_steps and step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    span = max(1, n_steps - config.warmup_steps)
    t = min(1.0, (step - config.warmup_steps) / span)
    f = config.lr_final_fraction
    return config.lr * (f + (1 - f) * 0.5 * (1 + math.cos(math.pi * t)))


class MVSSTrainer:
    """The network, optimiser, teacher, pose provider and prepared views of one adaptation run."""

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
        if hasattr(self.poses, "pair_gap"):  # a self-training pose network trains on gaps up to the pairs'
            self.poses.pair_gap = config.gap
        groups = [{"params": [p for p in self.network.parameters() if p.requires_grad], "lr": config.lr}]
        pose_params = list(self.poses.parameters())
        if pose_params:
            groups.append({"params": pose_params, "lr": config.pose_lr or config.lr})
        self.optimizer = torch.optim.Adam(groups, lr=config.lr, betas=tuple(config.betas),
                                          weight_decay=config.weight_decay)
        self.teacher: Optional[torch.nn.Module] = None
        if config.teacher in ("frozen", "ema"):
            self.teacher = copy.deepcopy(self.network).eval()
            for p in self.teacher.parameters():
                p.requires_grad_(False)
        self.replay = None
        if config.replay_images > 0:
            from adapt.mvss.replay import Replay

            self.replay = Replay(config.replay_scenes, 4, self.size, config.seed, config.table_repaint)
        self.views: dict[tuple[int, int], View] = {}
        self.cached_labels: dict[tuple[int, int], np.ndarray] = {}
        self.labels_round = -1
        self.step_index = 0
        self.result = AdaptResult()
        self.ddp: Optional[distributed.DataParallel] = None  # set by distributed.prepare in a data-parallel run
        self.forward_net = self.network                        # the training forward pass (DDP's when data-parallel)

    # ------------------------------------------------------------ preparation
    def _seed(self, *extra: int) -> int:
        s = self.config.seed * 1_000_003 + self.step_index
        for e in extra:
            s = s * 31 + e
        return s % (2**63 - 1)

    def prepare(self, sequences: Sequence[RGBDSequence], plan: PairSchedule, cache_dir: Optional[Path],
                progress: bool = False) -> None:
        """Track every sequence and build the network-size view of every frame a pair uses."""
        used: dict[int, set[int]] = {}
        for p in plan.pairs:
            used.setdefault(p.sequence, set()).update((p.r, p.t))
        timer = _Timer(self.result.seconds)
        for s in sorted(used):
            with timer("pose"):
                self.poses.prepare(s, sequences[s], cache_dir)
            with timer("prepare"):
                self.views.update(prepare_views(sequences[s], s, sorted(used[s]), self.size, self.config.seed,
                                                progress=progress))

    def round_of(self, step: int, n_steps: int) -> int:
        """The fusion round a step belongs to (the map is rebuilt at the start of each round)."""
        rounds = self.config.fusion_rounds if self.config.pseudo_labels == "fused" else 1
        return min(rounds - 1, step * rounds // max(1, n_steps))

    def refresh_labels(self, sequences: Sequence[RGBDSequence], round_index: int,
                       cache_dir: Optional[Path] = None) -> None:
        """(Re)compute the cached pseudo-labels for `round_index` (read back from cache_dir when saved)."""
        from adapt.mvss import pseudo_labels as pl

        cfg = self.config
        if round_index == self.labels_round or not pl.is_cached(cfg):
            return
        path = Path(cache_dir) / f"pseudo_labels_round{round_index}.npz" if cache_dir is not None else None
        if path is not None and path.is_file():
            self.cached_labels = pl.load_labels(path)
        else:
            with _Timer(self.result.seconds)("pseudo_labels"):
                net = self.teacher if (round_index == 0 and self.teacher is not None) else self.network
                self.cached_labels = distributed.compute_labels(
                    lambda views: pl.compute_labels(cfg, views, net, self.segmenter.clustering, self.poses, sequences),
                    self.views)
            if path is not None and distributed.is_writer():
                pl.save_labels(path, self.cached_labels)
        self.labels_round = round_index

    # ------------------------------------------------------------ one step
    def train_step(self, pairs: list[FramePair], sequences: Sequence[RGBDSequence], n_steps: int) -> dict:
        """One optimiser step over `pairs`; returns the log record."""
        from adapt.mvss import pseudo_labels as pl

        cfg = self.config
        timer = _Timer(self.result.seconds)
        rec: dict = {"step": self.step_index, "lr": learning_rate(cfg, self.step_index, n_steps), "pairs": []}
        needs_frames = self.poses.needs_frames
        valid_pairs, pose_losses = [], []
        for p in pairs:
            frames = (sequences[p.sequence][p.r], sequences[p.sequence][p.t]) if needs_frames else (None, None)
            with timer("pose"):
                pp = self.poses.pair(p.sequence, sequences[p.sequence], p.r, p.t, *frames)
            prec = {"sequence": p.sequence, "r": p.r, "t": p.t}
            if cfg.w_pose > 0 and self.poses.parameters():
                with timer("losses"):
                    pose_losses.append(self.poses.pose_loss(*frames))
            if not pp.valid:
                self.result.skipped_pose += 1
                prec["skipped"] = f"pose: {pp.reason}"
            else:
                valid_pairs.append((p, pp, prec))
            rec["pairs"].append(prec)
        terms: list[dict] = []
        emb = None
        pair_losses = self._losses
        if self.ddp is not None:  # data-parallel: a rank without a valid pair still joins DDP's forward pass
            pair_losses, emb = self.ddp.start_step(self, valid_pairs, pairs)
        if valid_pairs:
            keys = sorted({(p.sequence, i) for p, _, _ in valid_pairs for i in (p.r, p.t)})
            slot = {k: j for j, k in enumerate(keys)}
            with timer("forward"):
                rgb = torch.stack([self.views[k].rgb for k in keys])
                xyz = torch.stack([self.views[k].xyz for k in keys])
                self.network.train()
                if pl.is_cached(cfg):   # losses at the network's last internal resolution (labels subsampled)
                    emb, stride = self.forward_net.forward_strided(rgb, xyz)
                else:                   # the student's own clusters need the full-size embeddings
                    emb, stride = self.forward_net(rgb, xyz), 1
            with timer("pseudo_labels"):
                labels = self._step_labels(keys, emb)
            for p, pp, prec in valid_pairs:
                kr, kt = (p.sequence, p.r), (p.sequence, p.t)
                vr, vt = self.views[kr], self.views[kt]
                with timer("association"):
                    assoc = associate(labels[kr], labels[kt], vr.depth, vt.depth, vr.K, pp.T_t_r,
                                      iou_threshold=cfg.iou_threshold, direction=cfg.iou_direction)
                prec.update(objects_r=int(len(assoc.ids_r)), objects_t=int(len(assoc.ids_t)), matched=assoc.n_matched)
                self._watch_objects(0.5 * (len(assoc.ids_r) + len(assoc.ids_t)))
                if assoc.n_matched == 0:
                    self.result.skipped_no_match += 1
                    prec["skipped"] = "no matched objects"
                    continue
                with timer("losses"):
                    bg_scale = 1.0
                    if cfg.w_intra_background > 0 and cfg.background_intra_full_share > 0:
                        share = 0.5 * (plane_share(vr.height) + plane_share(vt.height))
                        bg_scale = min(1.0, share / cfg.background_intra_full_share)
                        prec["plane_share"] = round(float(share), 4)
                    pair_emb = emb[[slot[kr], slot[kt]]]
                    terms.append(pair_losses(pair_emb, assoc.labels_r[::stride, ::stride],
                                            assoc.labels_t[::stride, ::stride], bg_scale, len(terms)))
                self.result.trained += 1
                self.result.matched_total += assoc.n_matched
        if self.ddp is not None:  # the single-process pair seeds, then the mean over every rank's pairs
            terms = self.ddp.resolve(terms, timer, pose_losses)
        total, losses = self._combine(terms, pose_losses)
        if self.ddp is not None:
            total = self.ddp.global_mean(total, emb, self)
        if self.replay is not None and total is not None:
            with timer("losses"):
                replay = distributed.replay_loss(self.replay, self.network, self.step_index, cfg.replay_images)
            total = total + cfg.replay_weight * replay
            losses["replay"] = float(replay.detach())
        if total is not None and total.requires_grad:
            with timer("step"):
                for g in self.optimizer.param_groups[:1]:
                    g["lr"] = rec["lr"]
                if len(self.optimizer.param_groups) > 1:
                    self.optimizer.param_groups[1]["lr"] = (cfg.pose_lr or cfg.lr) * rec["lr"] / cfg.lr
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                self.optimizer.step()
                self._update_teacher()
        rec["losses"] = losses
        rec["total"] = float(total.detach()) if total is not None else None
        rec["seconds"] = {k: round(v, 4) for k, v in timer.step.items()}
        self.step_index += 1
        self.result.steps += 1
        self.result.pairs += len(pairs)
        return rec

    def _step_labels(self, keys: list[tuple[int, int]], emb: torch.Tensor) -> dict[tuple[int, int], np.ndarray]:
        """Pseudo-labels of the step's views: cached ones, or clusters of the student / EMA teacher."""
        from adapt.mvss import pseudo_labels as pl

        cfg = self.config
        if pl.is_cached(cfg):
            return {k: self.cached_labels[k] for k in keys}
        if cfg.teacher == "ema":
            with torch.no_grad():
                emb = self.teacher(torch.stack([self.views[k].rgb for k in keys]),
                                   torch.stack([self.views[k].xyz for k in keys]))
        opts = {**self.segmenter.clustering.to_dict()}
        opts.pop("seed", None)
        out = {}
        for j, k in enumerate(keys):
            lab = mean_shift_cluster(emb[j].detach(), self.views[k].valid, seed=self._seed(k[0], k[1]), **opts).numpy()
            out[k] = pl.ignore_raised_background(lab, self.views[k].height, cfg.background_ignore_above_m)
        return out

    def _watch_objects(self, n: float) -> None:
        """Warn (once) when the pseudo-labels hold far fewer objects than at the start: the self-training
        collapse (fewer, larger clusters make the contrastive loss easy while F falls)."""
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
                        "%d pairs; the network may be collapsing (merging objects); a frozen teacher "
                        "(teacher='frozen') avoids this", self.step_index, r.objects_recent, early, OBJECTS_WINDOW)

    @torch.no_grad()
    def _update_teacher(self) -> None:
        """EMA teacher: teacher <- m * teacher + (1 - m) * network (parameters and buffers)."""
        if self.config.teacher != "ema":
            return
        m = self.config.ema_momentum
        for t, s in zip(self.teacher.state_dict().values(), self.network.state_dict().values()):
            if t.dtype.is_floating_point:
                t.mul_(m).add_(s.detach(), alpha=1.0 - m)
            else:
                t.copy_(s)

    def _losses(self, emb: torch.Tensor, labels_r: np.ndarray, labels_t: np.ndarray, bg_scale: float,
                pair_index: int) -> dict[str, tuple[float, torch.Tensor]]:
        """The weighted loss terms of one associated pair; emb is 2xCxHxW (reference, target), the labels
        are the association's at the same resolution."""
        cfg = self.config
        lab_r = torch.from_numpy(np.ascontiguousarray(labels_r)).long().to(emb.device)
        lab_t = torch.from_numpy(np.ascontiguousarray(labels_t)).long().to(emb.device)
        gen = torch.Generator().manual_seed(self._seed(7, pair_index))
        terms: dict[str, tuple[float, torch.Tensor]] = {}
        if cfg.w_intra > 0:
            terms["intra"] = (cfg.w_intra, intra_cluster_loss(emb, torch.stack([lab_r, lab_t]), cfg.intra_alpha,
                                                              cfg.intra_pixels, generator=gen))
        if cfg.w_intra_background > 0:
            bg_only = torch.stack([torch.where(lab_r > 0, -1, lab_r), torch.where(lab_t > 0, -1, lab_t)])
            terms["intra_bg"] = (cfg.w_intra_background * bg_scale,
                                 intra_cluster_loss(emb, bg_only, cfg.intra_alpha, cfg.intra_pixels, generator=gen))
        if cfg.w_inter > 0:
            terms["inter"] = (cfg.w_inter, inter_cluster_loss(emb, torch.stack([lab_r, lab_t]), cfg.inter_delta,
                                                              cfg.intra_pixels, generator=gen))
        if cfg.w_mvss > 0:
            terms["mvss"] = (cfg.w_mvss, mvss_loss(emb[0], emb[1], lab_r, lab_t, cfg.tau))
        if cfg.w_dense > 0:
            terms["dense"] = (cfg.w_dense, dense_loss(emb[0], emb[1], lab_r, lab_t, cfg.tau, cfg.dense_anchors,
                                                      cfg.dense_negatives, cfg.dense_hard_threshold, gen,
                                                      background_anchors=cfg.dense_background_anchors))
        if not terms and not (cfg.w_pose > 0 and self.poses.parameters()):
            raise ConfigError("adapt: every loss weight is 0, nothing to train")
        return terms

    def _combine(self, terms: list[dict], pose_losses: list) -> tuple[Optional[torch.Tensor], dict]:
        """Mean over the trained pairs of their weighted sums (+ w_pose x the mean pose loss)."""
        total = None
        losses: dict[str, float] = {}
        if terms:
            total = sum(sum(w * l for w, l in t.values()) for t in terms) / len(terms)
            for name in terms[0]:
                losses[name] = float(np.mean([float(t[name][1].detach()) for t in terms if name in t]))
        pose_losses = [p for p in pose_losses if p is not None]
        if pose_losses:
            pose = torch.stack(pose_losses).mean()
            total = self.config.w_pose * pose if total is None else total + self.config.w_pose * pose
            losses["pose"] = float(pose.detach())
        return total, losses

    @torch.no_grad()
    def tune_clustering(self, base: dict, max_views: int = TUNE_VIEWS) -> Optional[tuple[dict, float]]:
        """The mean-shift options (adapt.train_seg.TUNE_GRID over `base`) whose clusters of the adapted
        network agree best (mean Overlap F) with the cached pseudo-labels of up to `max_views` views spread
        over the video; None without cached pseudo-labels. The network decides how it embeds the target,
        the pseudo-labels (label-free) decide how those embeddings are cut into objects."""
        from adapt.train_seg import best_clustering, clustering_scores

        keys = [k for k in sorted(self.cached_labels) if (self.cached_labels[k] > 0).any()]
        if not keys:
            return None
        keys = [keys[i] for i in np.unique(np.linspace(0, len(keys) - 1, min(max_views, len(keys))).astype(int))]

        def score(ks: list) -> np.ndarray:
            was_training = self.network.training
            self.network.eval()
            try:
                items = []
                for s in range(0, len(ks), 8):
                    batch = ks[s:s + 8]
                    with torch.no_grad():
                        emb = self.network(torch.stack([self.views[k].rgb for k in batch]),
                                           torch.stack([self.views[k].xyz for k in batch])).cpu()
                    items += [(self.cached_labels[k], emb[j], self.views[k].valid.cpu()) for j, k in enumerate(batch)]
            finally:
                self.network.train(was_training)
            return clustering_scores(base, items)

        # data-parallel: each rank scores a share of the views
        best, table = best_clustering(base, distributed.map_items(score, keys))
        return best, max(t[1] for t in table)

    # -------------------------------------------------------- resume state
    def training_state(self, done: bool = False) -> dict:
        r = self.result
        return {
            "step": self.step_index, "done": done, "optimizer": self.optimizer.state_dict(),
            "poses": self.poses.state_dict(), "config": self.config.to_dict(),
            "teacher": self.teacher.state_dict() if self.teacher is not None else None,
            "counters": {**{k: getattr(r, k) for k in AdaptResult._COUNTERS}, "seconds": dict(r.seconds)},
        }

    def load_training_state(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.poses.load_state_dict(state.get("poses") or {})
        if self.teacher is not None:
            self.teacher.load_state_dict(state["teacher"])
        self.step_index = int(state["step"])
        for k, v in (state.get("counters") or {}).items():
            setattr(self.result, k, v)


def check_resumable(state: dict, config: AdaptConfig, path: Path) -> None:
    """Refuse to resume a checkpoint made with other options (nothing is written before this check)."""
    mine, theirs = config.to_dict(), dict(state.get("config") or {})
    diff = sorted(k for k in mine if k != "checkpoint_every" and mine.get(k) != theirs.get(k))
    if diff:
        raise ConfigError(f"adapt: cannot resume {path}: it was made with other options "
                          f"{ {k: (theirs.get(k), mine.get(k)) for k in diff} } (checkpoint, now); use another "
                          f"output folder or start over")


# ------------------------------------------------------------------ the run
#: sources whose pseudo-labels do not depend on the network: a further fit pass trains on the same labels
FIT_SOURCES = ("geometric", "oracle")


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
    device: Optional[str] = None,
) -> AdaptResult:
    """Adapt `segmenter` (its network is trained in place) on `sequences` without labels.

    One pass of the schedule, then, while the tuned clusters agree with the pseudo-labels at less than
    `config.fit_agreement` (a network that has not learnt them yet, e.g. on a short video of many
    segments), another pass from where the network stands, up to `config.fit_passes` in all. Pass k > 1
    runs in out_dir/passK; the last pass's checkpoint is then copied to out_dir/checkpoint.pt.

    Args:
        out_dir: where the run log (log.jsonl), config.json, trajectories, cached pseudo-labels,
            checkpoint.pt (every `config.checkpoint_every` steps and at the end; loadable with
            `adapt.checkpoint.load_segmenter`) and summary.json go. None: nothing is written.
        resume: continue from out_dir/checkpoint.pt when it exists (same options required).
        stop_after: stop after this many steps of this call (interruption tests, learning curves).
        trajectory_dir: where tracked trajectories are cached (default: out_dir).
        device: where the network trains ("cpu", "cuda"; None: where it is). Under torchrun (WORLD_SIZE > 1, after
            `adapt.mvss.distributed.init_from_env`) the run is data-parallel: see that module.
    Raises:
        NothingTrainedError: no pair was trained (every pose invalid, no matched object, no depth).
    """
    config = config or AdaptConfig()
    out_dir = Path(out_dir) if out_dir is not None else None
    final = out_dir / CHECKPOINT if out_dir is not None else None
    done_before, agreements_before, walls_before = 1, [], []
    if final is not None and resume and final.is_file():
        before = read_checkpoint(final).get("meta") or {}
        done_before, agreements_before = int(before.get("fit_passes", 1)), list(before.get("fit_agreements", []))
        walls_before = list(before.get("fit_wall_seconds", []))
    args = dict(resume=resume, progress=progress, meta=meta, device=device)
    res = _adapt_pass(sequences, segmenter, config, out_dir, stop_after=stop_after,
                      trajectory_dir=trajectory_dir, **args)
    agreements = agreements_before or [res.clustering_agreement]
    walls = walls_before or [res.wall_seconds]
    passes = done_before
    while (done_before == 1 and res.finished and passes < config.fit_passes and config.pseudo_labels in FIT_SOURCES
           and config.pose != "sfm"   # its pose network trains jointly: a further pass would start it afresh
           and res.clustering_agreement is not None and res.clustering_agreement < config.fit_agreement):
        passes += 1
        log.info("adapt: the clusters agree with the pseudo-labels at %.3f Overlap F (< %.2f): fit pass %d of at "
                 "most %d", res.clustering_agreement, config.fit_agreement, passes, config.fit_passes)
        res = _adapt_pass(sequences, segmenter, config, out_dir / f"pass{passes}" if out_dir is not None else None,
                          trajectory_dir=trajectory_dir or out_dir, **args)
        agreements.append(res.clustering_agreement)
        walls.append(res.wall_seconds)
    res.fit_passes = passes
    if passes > 1 and out_dir is not None and distributed.is_writer():
        # the last pass's checkpoint and summary become the run's, marked so that a rerun stops there
        last_dir = out_dir / f"pass{passes}" if passes > done_before else out_dir
        fit = {"fit_passes": passes, "fit_agreements": agreements, "fit_wall_seconds": walls}
        last = read_checkpoint(last_dir / CHECKPOINT)
        save_checkpoint(final, segmenter.network, segmenter.size, segmenter.clustering, training=last.get("training"),
                        meta={**(last.get("meta") or {}), **fit})
        summary = json.loads((last_dir / "summary.json").read_text(encoding="utf-8"))
        atomic_write_json(out_dir / "summary.json", {**summary, **fit})
    return res


def _adapt_pass(
    sequences: Sequence[RGBDSequence],
    segmenter: Segmenter,
    config: AdaptConfig,
    out_dir: Optional[Path] = None,
    resume: bool = True,
    progress: bool = False,
    stop_after: Optional[int] = None,
    meta: Optional[dict] = None,
    trajectory_dir: Optional[Path] = None,
    device: Optional[str] = None,
) -> AdaptResult:
    """One pass of the schedule (see `adapt`)."""
    plan = PairSchedule(all_pairs([len(s) for s in sequences], config.gap, config.stride,
                                  config.max_pairs_per_sequence),
                        config.schedule, config.pairs_per_step, config.epochs, config.steps, config.seed)
    if len(plan) == 0:
        raise ConfigError(f"adapt: no frame pair with gap {config.gap} in sequences of lengths "
                          f"{[len(s) for s in sequences]}")
    out_dir = Path(out_dir) if out_dir is not None else None
    ckpt_path = out_dir / CHECKPOINT if out_dir else None
    log_path = out_dir / RUN_LOG if out_dir else None
    ckpt = None
    if ckpt_path is not None and resume and ckpt_path.is_file():
        ckpt = read_checkpoint(ckpt_path)
        if ckpt.get("training"):
            check_resumable(ckpt["training"], config, ckpt_path)
    dp = distributed.current()
    if dp is not None:
        device = str(dp.device)
    if device is not None and torch.device(device).type != "cpu" and config.pose == "sfm":
        raise ConfigError(f"adapt: --pose sfm trains its pose network on the CPU only; use --device cpu "
                          f"(not {device}), or another --pose")
    if device is not None:
        segmenter.network.to(device)
    trainer = MVSSTrainer(segmenter, config)
    base_clustering = segmenter.clustering.to_dict()   # tuning starts from the given options, also on resume
    t_start = time.perf_counter()
    writer = distributed.is_writer()
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        if writer:
            atomic_write_json(out_dir / "config.json", config.to_dict())
        if ckpt is not None and ckpt.get("training"):
            segmenter.network.load_state_dict(ckpt["state_dict"])
            trainer.load_training_state(ckpt["training"])
            distributed.after_resume(trainer)
            log.info("resuming %s at step %d of %d", ckpt_path, trainer.step_index, len(plan))
        if writer:
            _truncate_log(log_path, trainer.step_index)
    wall_before = trainer.result.wall_seconds
    distributed.prepare(trainer, sequences, plan, trajectory_dir or out_dir, progress)
    _check_pairs_have_poses(trainer, plan, sequences)

    def save(done: bool) -> None:
        if ckpt_path is None:
            return
        trainer.result.wall_seconds = wall_before + time.perf_counter() - t_start
        training = distributed.training_state(trainer, done)
        if writer:
            save_checkpoint(ckpt_path, segmenter.network, segmenter.size, segmenter.clustering,
                            training=training, meta={**(meta or {}), "kind": "mvss-adapted"})

    bar = None
    if progress and writer:
        from tqdm import tqdm

        bar = tqdm(total=len(plan), initial=trainer.step_index, desc="adapt", unit="step")
    done_here = 0
    while trainer.step_index < len(plan):
        if stop_after is not None and done_here >= stop_after:
            break
        k = trainer.step_index
        trainer.refresh_labels(sequences, trainer.round_of(k, len(plan)), out_dir)
        rec = distributed.merge_record(trainer.train_step(distributed.step_pairs(plan.step(k)), sequences, len(plan)))
        done_here += 1
        if log_path is not None and writer:
            with open(log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(rec) + "\n")
        if bar is not None:
            bar.set_postfix(loss=f"{rec['total']:.3f}" if rec["total"] is not None else "-",
                            trained=trainer.result.trained, skipped=trainer.result.skipped_pose)
            bar.update(1)
        every = config.checkpoint_every
        if every and trainer.step_index % every == 0 and trainer.step_index < len(plan):
            save(False)
    if bar is not None:
        bar.close()
    finished = trainer.step_index >= len(plan)
    if finished and config.tune_clustering:
        # a resumed finished run has not loaded the pseudo-labels yet (they come from the cache file)
        trainer.refresh_labels(sequences, trainer.round_of(len(plan) - 1, len(plan)), out_dir)
        tuned = trainer.tune_clustering(base_clustering)
        if tuned is None:
            log.warning("adapt: tune_clustering: no cached pseudo-labels with an object (source %r, teacher %r); "
                        "the clustering options stay as they were", config.pseudo_labels, config.teacher)
        else:
            segmenter.clustering = ClusterOptions.from_dict(tuned[0])
            trainer.result.clustering, trainer.result.clustering_agreement = tuned
            log.info("adapt: clustering options tuned on the pseudo-labels: %s (Overlap F %.3f)", *tuned)
    save(finished)
    res = distributed.merged_result(trainer.result)
    res.wall_seconds = wall_before + time.perf_counter() - t_start
    res.peak_rss_mb = peak_rss_mb()
    res.out_dir = out_dir
    res.trajectories = dict(trainer.poses.trajectories)
    res.poses = trainer.poses
    res.finished = finished
    if out_dir is not None and writer:
        atomic_write_json(out_dir / "summary.json", {**res.as_dict(), "finished": finished,
                                                     "steps_scheduled": len(plan)})
    distributed.barrier()  # data-parallel: every rank leaves the run together (none tears down mid-write)
    if finished and res.trained == 0:
        raise NothingTrainedError(
            f"adapt: no pair was trained in {res.pairs} pairs: {res.skipped_pose} failed the pose check, "
            f"{res.skipped_no_match} had no matched object (no valid depth or no segment seen in both views)")
    return res


def _check_pairs_have_poses(trainer: MVSSTrainer, plan: PairSchedule, sequences) -> None:
    """Tracked and ground-truth poses are known before training: stop early, with the reason, when no
    pair has a valid pose; otherwise log how many pairs will be skipped."""
    if trainer.poses.needs_frames:
        return
    bad: dict[str, int] = {}
    for p in plan.pairs:
        pp = trainer.poses.pair(p.sequence, sequences[p.sequence], p.r, p.t, None, None)
        if not pp.valid:
            bad[pp.reason or "invalid"] = bad.get(pp.reason or "invalid", 0) + 1
    n_bad = sum(bad.values())
    if n_bad == len(plan.pairs):
        reasons = "; ".join(f"{n} x {r}" for r, n in sorted(bad.items(), key=lambda x: -x[1])[:3])
        raise NothingTrainedError(f"adapt: none of the {len(plan.pairs)} pairs has a reliable pose "
                                  f"(pose source {trainer.config.pose!r}: {reasons})")
    if n_bad:
        log.warning("adapt: %d of %d pairs have no reliable pose and will be skipped", n_bad, len(plan.pairs))


def _truncate_log(path: Path, step: int) -> None:
    """Keep only the records of steps before `step` (a resumed run rewrites what came after)."""
    if not path.is_file():
        return
    keep = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and json.loads(ln)["step"] < step]
    atomic_write_text(path, "".join(ln + "\n" for ln in keep))


def read_log(path: Path) -> list[dict]:
    """The records of a run log."""
    return [json.loads(ln) for ln in Path(path).read_text(encoding="utf-8").splitlines() if ln.strip()]
