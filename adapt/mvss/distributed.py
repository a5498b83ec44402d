"""Data-parallel MVSS adaptation over several processes (torch.distributed + DistributedDataParallel).

A run started by `torchrun` (WORLD_SIZE, RANK, LOCAL_RANK and the env:// rendezvous variables in the
environment) joins the process group with `init_from_env`: backend "nccl" when the device is CUDA,
"gloo" otherwise. A single process (no WORLD_SIZE, or 1) creates no process group, and every helper
here then leaves the trainer's single-process path untouched.

How a data-parallel run divides the work:
- preparation: each rank tracks, and builds the views of, its share of the sequences (balanced by
  frame count); the views and trajectories are then all-gathered so that every rank holds all of
  them. The cached pseudo-labels are computed the same way, per sequence, and gathered.
- training: every rank walks the same schedule (`PairSchedule.step(k)`, whose `pairs_per_step` is
  the global batch) and takes a contiguous, balanced block of each step's pairs. Each loss term is
  seeded with the pair's index among the step's trained pairs in the single-process order, and the
  per-rank loss is scaled by world_size x local trained pairs / global trained pairs, so that the
  gradient DDP averages equals the single-process mean over the global batch. Replay: each rank
  computes the replay loss on its contiguous block of the step's replayed images (the images, their
  augmentation and pixel draws those of one process), weighted by its share of them and by
  world_size, in the same backward pass as its pair losses; DDP's average is then the single-process
  gradient of the replay loss over all the images.
- a pose network trained jointly (`--pose sfm`, outside DDP): rank 0 prepares it (its self-training on
  the first sequence) and every rank starts from its weights; each rank's L_pose (a mean over its
  scheduled pairs) is weighted by world_size x its share of the step's pose losses, and the pose
  network's gradients are all-reduced and averaged before every optimiser step.
- output: rank 0 alone writes the checkpoint, run log, cached pseudo-labels and summary (atomic
  writers); the run log holds the whole step (every rank's pairs, in schedule order); counters in
  the checkpoint and summary are sums over the ranks. Trajectory caches are written by the rank
  that tracked the sequence (one writer per file).

Helpers for commands built on adaptation runs (`mvss compare`): `from_writer` (one decision, taken on
rank 0, for every rank), `map_sequences` and `evaluate` (work per sequence split over the ranks and
gathered in sequence order).
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np
import torch
import torch.distributed as dist

from mvss_geo.errors import ConfigError, DataError, MvssError

log = logging.getLogger(__name__)

#: additive AdaptResult counters (summed over the ranks; the others are taken from rank 0 or combined)
ADDITIVE = ("pairs", "trained", "skipped_pose", "skipped_no_match", "matched_total", "objects_early_sum",
            "objects_early_n")

_CURRENT: Optional["DataParallel"] = None


@dataclass
class DataParallel:
    """This process's place in the process group."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: str

    def __post_init__(self) -> None:
        self.ddp: Optional[torch.nn.Module] = None
        self.sequences: set[int] = set()
        self._counts: list[int] = []        # trained pairs per rank in this step
        self._pose_counts: list[int] = []   # pose losses (a trained pose network: one per scheduled pair) per rank
        self._terms: list[dict] = []
        self._pose: list[torch.Tensor] = []

    # ---------------------------------------------------------------- helpers
    def all_gather(self, obj: Any) -> list:
        out: list = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def gather_or_raise(self, fn: Callable[[], Any]) -> list:
        """Run fn on every rank and gather its results; an error on any rank is raised on every rank
        (so that no rank waits forever in the next collective)."""
        try:
            res, err = fn(), None
        except MvssError as exc:
            res, err = None, exc
        parts = self.all_gather((res, err))
        for r, (_, e) in enumerate(parts):
            if e is not None:
                if r != self.rank:
                    log.error("rank %d failed: %s", r, e)
                raise e
        return [p for p, _ in parts]

    def block(self, n: int) -> slice:
        """This rank's contiguous share of n items (sizes differ by at most one, lower ranks first)."""
        base, extra = divmod(n, self.world_size)
        start = self.rank * base + min(self.rank, extra)
        return slice(start, start + base + (1 if self.rank < extra else 0))

    # ------------------------------------------------------------ training
    def wrap(self, network: torch.nn.Module) -> None:
        """DistributedDataParallel over the network (both forward kinds of the trainer go through it)."""
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        self.ddp = DistributedDataParallel(_Forward(network), device_ids=ids)

    def forward_strided(self, rgb: torch.Tensor, xyz: torch.Tensor) -> tuple[torch.Tensor, int]:
        emb, stride = self.ddp(rgb, xyz, True)
        return emb, int(stride)

    def __call__(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        return self.ddp(rgb, xyz, False)[0]

    def start_step(self, trainer, valid_pairs: list, pairs: list) -> tuple[Callable, Optional[torch.Tensor]]:
        """(`trainer._losses` deferred until the pairs' global indices are known (`resolve`), the embeddings
        of a forward pass of this rank's first view when it has no valid pair: every rank runs DDP's forward
        at the same point of every step, as DDP's forward may hold a collective)."""
        def defer(*args):
            return (trainer._losses, args[:-1])

        emb = None
        if not valid_pairs:
            from adapt.mvss import pseudo_labels as pl

            v = trainer.views[(pairs[0].sequence, pairs[0].r)]
            trainer.network.train()
            if pl.is_cached(trainer.config):
                emb = self.forward_strided(v.rgb[None], v.xyz[None])[0]
            else:
                emb = self(v.rgb[None], v.xyz[None])
        return defer, emb

    def resolve(self, terms: list, timer, pose_losses: list) -> list[dict]:
        """Evaluate the deferred loss terms with their single-process pair index: this rank's block of
        the step comes after the trained pairs of the lower ranks. pose_losses: this rank's L_pose terms
        of a trained pose network (None entries: pairs without one)."""
        self._pose = [p for p in pose_losses if p is not None]
        counts = self.all_gather((len(terms), len(self._pose)))
        self._counts, self._pose_counts = [int(c) for c, _ in counts], [int(m) for _, m in counts]
        offset = sum(self._counts[:self.rank])
        with timer("losses"):
            self._terms = [fn(*args, offset + j) for j, (fn, args) in enumerate(terms)]
        return self._terms

    def global_mean(self, total: Optional[torch.Tensor], emb: torch.Tensor, trainer) -> Optional[torch.Tensor]:
        """This rank's loss such that DDP's average of the gradients is the gradient of the mean over every
        rank's trained pairs (+ w_pose x the mean L_pose over every rank's scheduled pairs). A rank without
        a trained pair contributes a zero loss through the network (DDP needs every rank in every backward
        pass); no rank steps when nothing was trained anywhere.
        emb: this step's embeddings on this rank (every rank has run the forward pass, see `start_step`)."""
        n, n_all = self._counts[self.rank], sum(self._counts)
        m, m_all = self._pose_counts[self.rank], sum(self._pose_counts)
        if n_all == 0 and m_all == 0:   # as one process: no optimiser step (DDP still gets its backward pass)
            (0.0 * emb.sum()).backward()
            trainer.optimizer.zero_grad(set_to_none=True)
            return None
        if m_all == 0:
            return total * (self.world_size * n / n_all) if n else 0.0 * emb.sum()
        loss = 0.0 * emb.sum()
        if n:
            loss = trainer._combine(self._terms, [])[0] * (self.world_size * n / n_all)
        if m:
            loss = loss + trainer.config.w_pose * torch.stack(self._pose).mean() * (self.world_size * m / m_all)
        return loss

    def before_step(self, trainer) -> None:
        """Before the optimiser steps (a trained pose network only): average the pose network's gradients
        over the ranks (it is outside DDP; each rank's L_pose is weighted by its share, see `global_mean`),
        and leave without a gradient what one process leaves without one: the pose network when no rank
        has a pose loss, the segmenter when no rank trained a pair and nothing is replayed (the zero
        losses through the network gave it zeros, which Adam would count as a step)."""
        if sum(self._counts) == 0 and trainer.replay is None:
            for p in trainer.network.parameters():
                p.grad = None
        params = trainer.poses.parameters()
        if sum(self._pose_counts) == 0:
            for p in params:
                p.grad = None
            return
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world_size
        i = 0
        for p in params:
            p.grad = flat[i:i + p.numel()].view_as(p).clone()
            i += p.numel()


class _Forward(torch.nn.Module):
    """The network's full-size or strided forward pass behind one `forward` (what DDP wraps)."""

    def __init__(self, network: torch.nn.Module) -> None:
        super().__init__()
        self.network = network

    def forward(self, rgb: torch.Tensor, xyz: torch.Tensor, strided: bool):
        if strided:
            return self.network.forward_strided(rgb, xyz)
        return self.network(rgb, xyz), 1


# -------------------------------------------------------------- process group
def launched_world() -> tuple[int, int, int]:
    """(rank, world size, local rank) of a process started by torchrun; (0, 1, 0) otherwise."""
    env = os.environ
    try:
        world = int(env.get("WORLD_SIZE", "1"))
        rank, local = int(env.get("RANK", "0")), int(env.get("LOCAL_RANK", env.get("RANK", "0")))
    except ValueError as exc:
        raise ConfigError(f"distributed launch: WORLD_SIZE/RANK/LOCAL_RANK must be integers: {exc}") from None
    if world < 1 or not 0 <= rank < world:
        raise ConfigError(f"distributed launch: RANK {rank} outside WORLD_SIZE {world}")
    return rank, world, local


def init_from_env(device: str = "cpu", timeout_s: Optional[float] = None) -> Optional[DataParallel]:
    """Join torchrun's process group (env:// rendezvous) when launched with WORLD_SIZE > 1.

    Returns None for a single process (no process group is created). Backend: nccl for CUDA, gloo otherwise.
    timeout_s: how long a collective waits for the other ranks (None: torch's default, 30 minutes for gloo).
    """
    global _CURRENT
    rank, world, local = launched_world()
    if world == 1:
        return None
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device available")
        dev = torch.device("cuda", local % torch.cuda.device_count())
        torch.cuda.set_device(dev)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if not dist.is_initialized():
        import datetime

        timeout = None if timeout_s is None else datetime.timedelta(seconds=timeout_s)
        dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world, timeout=timeout)
    _CURRENT = DataParallel(rank, world, local, dev, backend)
    log.info("data-parallel rank %d of %d (%s, %s)", rank, world, backend, dev)
    return _CURRENT


def shutdown() -> None:
    """Leave the process group (end of a data-parallel run)."""
    global _CURRENT
    if _CURRENT is not None and dist.is_initialized():
        dist.destroy_process_group()
    _CURRENT = None


def current() -> Optional[DataParallel]:
    """The process group of this run, or None for a single process."""
    return _CURRENT


def is_writer() -> bool:
    """Whether this process writes the run's files (rank 0, or the only process)."""
    return _CURRENT is None or _CURRENT.rank == 0


def barrier() -> None:
    if _CURRENT is not None:
        dist.barrier()


# ------------------------------------------------------------- trainer hooks
def check_supported(config, world_size: int) -> None:
    """Options a data-parallel run does not support (their parameters or losses are outside DDP)."""
    if config.pairs_per_step < world_size:
        raise ConfigError(f"data-parallel adapt: pairs_per_step ({config.pairs_per_step}, the global batch) must be "
                          f">= the number of processes ({world_size})")


def assign_sequences(lengths: dict[int, int], world_size: int) -> list[set[int]]:
    """Sequences per rank, longest first to the least loaded rank (tracking time grows with the frames)."""
    load, share = [0] * world_size, [set() for _ in range(world_size)]
    for s in sorted(lengths, key=lambda s: (-lengths[s], s)):
        r = int(np.argmin(load))
        share[r].add(s)
        load[r] += lengths[s]
    return share


def prepare(trainer, sequences, plan, cache_dir, progress: bool) -> None:
    """`trainer.prepare` of every sequence; data-parallel: of this rank's share, then gathered."""
    dp = _CURRENT
    if dp is None:
        trainer.prepare(sequences, plan, cache_dir, progress)
        _to_device(trainer)
        return
    from adapt.mvss.pairs import PairSchedule

    check_supported(trainer.config, dp.world_size)
    used = sorted({p.sequence for p in plan.pairs})
    if trainer.poses.parameters():
        _prepare_pose_network(trainer, dp, sequences, used[0], cache_dir)
    dp.sequences = assign_sequences({s: len(sequences[s]) for s in used}, dp.world_size)[dp.rank]
    mine = PairSchedule([p for p in plan.pairs if p.sequence in dp.sequences], "paper", 1)
    t0 = time.perf_counter()

    def work():
        trainer.prepare(sequences, mine, cache_dir, progress and dp.rank == 0)
        return ({k: v for k, v in trainer.views.items() if k[0] in dp.sequences},
                {s: t for s, t in trainer.poses.trajectories.items() if s in dp.sequences})

    for views, trajectories in dp.gather_or_raise(work):
        trainer.views.update(views)
        trainer.poses.trajectories.update(trajectories)
    log.info("rank %d: prepared sequences %s, gathered %d views in %.1f s", dp.rank, sorted(dp.sequences),
             len(trainer.views), time.perf_counter() - t0)
    _to_device(trainer)
    dp.wrap(trainer.network)
    trainer.ddp = trainer.forward_net = dp


def _prepare_pose_network(trainer, dp: DataParallel, sequences, first: int, cache_dir) -> None:
    """A pose network trained jointly (`--pose sfm`): rank 0 prepares it on the first sequence, as one
    process does (its optional self-training), and every rank starts from rank 0's weights; its gradients
    are averaged before each optimiser step (`DataParallel.before_step`). On the CPU only: `adapt` refuses a
    GPU device with `--pose sfm` before it gets here."""
    def prepare_first() -> dict:
        t0 = time.perf_counter()
        trainer.poses.prepare(first, sequences[first], cache_dir)
        seconds = trainer.result.seconds
        seconds["pose"] = seconds.get("pose", 0.0) + time.perf_counter() - t0
        return trainer.poses.state_dict()

    state = from_writer(prepare_first)
    if dp.rank != 0:
        trainer.poses.load_state_dict(state)
    trainer.optimizer.register_step_pre_hook(lambda *_: dp.before_step(trainer))


def _to_device(trainer) -> None:
    """Move the views' tensors to the network's device (nothing to do on the CPU)."""
    device = next(trainer.network.parameters()).device
    if device.type == "cpu":
        return
    for v in trainer.views.values():
        v.rgb, v.xyz, v.valid = v.rgb.to(device), v.xyz.to(device), v.valid.to(device)


def compute_labels(fn: Callable[[dict], dict], views: dict) -> dict:
    """fn(views) -> labels; data-parallel: each rank labels the views of its sequences, then all are gathered.
    Labels depend only on their own sequence (and the network, the same on every rank)."""
    dp = _CURRENT
    if dp is None:
        return fn(views)
    mine = {k: v for k, v in views.items() if k[0] in dp.sequences}

    def work():
        try:
            return fn(mine) if mine else {}, None
        except DataError as exc:   # "no object in any frame" is judged over every rank's sequences
            return {}, exc

    out: dict = {}
    errors = []
    for labels, err in dp.gather_or_raise(work):
        out.update(labels)
        if err is not None:
            errors.append(err)
    if errors and not any((lab > 0).any() for lab in out.values()):
        raise errors[0]
    return out


def step_pairs(pairs: list) -> list:
    """This rank's block of a step's pairs (all of them in one process)."""
    return pairs if _CURRENT is None else pairs[_CURRENT.block(len(pairs))]


def replay_loss(replay, network: torch.nn.Module, step: int, images: int) -> torch.Tensor:
    """The step's replay loss (`adapt.mvss.replay.Replay.loss`); data-parallel: of this rank's block of the
    images, x world_size, so that DDP's average of the gradients is that of the loss over all of them. The
    network (not its DDP wrapper) runs the replay forward: DDP's all-reduce hooks sit on the parameters, so
    the replay gradient is averaged with the pair losses' in the step's one backward pass."""
    dp = _CURRENT
    if dp is None:
        return replay.loss(network, step, images)
    return dp.world_size * replay.loss(network, step, images, dp.block(images))


def merge_record(rec: dict) -> dict:
    """The log record of the whole step: every rank's pairs in schedule order, losses averaged over the
    trained pairs (replay: over every image), the total as one process computes it."""
    dp = _CURRENT
    if dp is None:
        return rec
    recs = dp.all_gather(rec)
    out = dict(recs[0])
    out["pairs"] = [p for r in recs for p in r["pairs"]]
    counts = [sum(1 for p in r["pairs"] if "skipped" not in p and "matched" in p) for r in recs]
    losses: dict = {}
    for name in dict.fromkeys(n for r in recs for n in r["losses"]):
        if name == "replay":   # each rank's share x world_size (`replay_loss`): their mean is the whole loss
            losses[name] = float(np.mean([r["losses"][name] for r in recs if name in r["losses"]]))
            continue
        weights = dp._pose_counts if name == "pose" else counts   # L_pose: a mean over the scheduled pairs
        w = [(c, r["losses"][name]) for c, r in zip(weights, recs) if name in r["losses"] and c > 0]
        if w:
            losses[name] = float(sum(c * v for c, v in w) / sum(c for c, _ in w))
    out["losses"] = losses
    totals = [r["total"] for r in recs]
    out["total"] = None if all(t is None for t in totals) else sum(t or 0.0 for t in totals) / dp.world_size
    out["seconds"] = {k: max(r["seconds"].get(k, 0.0) for r in recs)
                      for k in dict.fromkeys(k for r in recs for k in r["seconds"])}
    return out


def merged_counters(result) -> dict:
    """The run's counters over every rank (additive ones summed; the collapse watch combined)."""
    mine = {k: getattr(result, k) for k in type(result)._COUNTERS}
    dp = _CURRENT
    if dp is None:
        return mine
    parts = dp.all_gather(mine)
    out = dict(parts[0])
    for k in ADDITIVE:
        out[k] = type(parts[0][k])(sum(p[k] for p in parts))
    out["collapse_warned"] = any(p["collapse_warned"] for p in parts)
    n = [p["objects_early_n"] for p in parts]
    out["objects_recent"] = float(sum(p["objects_recent"] * w for p, w in zip(parts, n)) / sum(n)) if sum(n) else 0.0
    return out


def training_state(trainer, done: bool) -> dict:
    """`trainer.training_state` with the counters of every rank."""
    state = trainer.training_state(done)
    if _CURRENT is not None:
        state["counters"] = {**merged_counters(trainer.result), "seconds": state["counters"]["seconds"]}
    return state


def merged_result(result):
    """The run's AdaptResult over every rank (the same object in one process)."""
    if _CURRENT is None:
        return result
    for k, v in merged_counters(result).items():
        setattr(result, k, v)
    return result


def after_resume(trainer) -> None:
    """A resumed checkpoint holds every rank's counters: rank 0 keeps them, the others count from zero."""
    if _CURRENT is not None and _CURRENT.rank != 0:
        for k in ADDITIVE:
            setattr(trainer.result, k, type(getattr(trainer.result, k))(0))


def on_writer(fn: Callable[[], Any]) -> Any:
    """fn() on rank 0 only (the only process: just fn()); its error is raised on every rank, and no rank
    goes on before rank 0 is done (e.g. claiming the output folder). The other ranks get None."""
    return _writer_call(fn, share=False)


def from_writer(fn: Callable[[], Any]) -> Any:
    """As `on_writer`, and every rank gets rank 0's result (it must pickle): one decision for all, e.g.
    whether a finished row is on disk."""
    return _writer_call(fn, share=True)


def alone_on_writer(fn: Callable[[], Any]) -> Any:
    """As `from_writer`, with fn run on rank 0 as a single process (no collective inside it: e.g. an
    adaptation whose global batch is smaller than the process count) while the other ranks wait."""
    def alone():
        global _CURRENT
        saved, _CURRENT = _CURRENT, None
        try:
            return fn()
        finally:
            _CURRENT = saved

    return from_writer(alone)


def world_size() -> int:
    """The number of processes of this run (1 without a process group)."""
    return 1 if _CURRENT is None else _CURRENT.world_size


def _writer_call(fn: Callable[[], Any], share: bool) -> Any:
    dp = _CURRENT
    if dp is None:
        return fn()
    res, err = None, None
    if dp.rank == 0:
        try:
            res = fn()
        except MvssError as exc:
            err = exc
    parts = dp.all_gather((res if share else None, err))
    if parts[0][1] is not None:
        raise parts[0][1]
    return res if dp.rank == 0 else parts[0][0]


def map_sequences(fn: Callable[[int], Any], lengths: list[int]) -> list:
    """[fn(i) for each sequence i]; data-parallel: each rank runs fn on its share of the sequences
    (`assign_sequences` by length) and the results are gathered into sequence order on every rank.
    An error on any rank is raised on every rank."""
    dp = _CURRENT
    if dp is None:
        return [fn(i) for i in range(len(lengths))]
    mine = sorted(assign_sequences(dict(enumerate(lengths)), dp.world_size)[dp.rank])
    out: dict = {}
    for part in dp.gather_or_raise(lambda: {i: fn(i) for i in mine}):
        out.update(part)
    return [out[i] for i in range(len(lengths))]


def map_items(fn: Callable[[list], np.ndarray], items: list) -> np.ndarray:
    """fn(items) (an array with one row per item); data-parallel: each rank runs fn on every world-size-th
    item and the rows are gathered back into item order on every rank."""
    dp = _CURRENT
    if dp is None or len(items) < 2:
        return fn(items)
    mine = list(range(dp.rank, len(items), dp.world_size))
    parts = dp.gather_or_raise(lambda: (mine, fn([items[i] for i in mine]) if mine else None))
    rows: dict = {}
    for idx, arr in parts:
        rows.update({i: arr[j] for j, i in enumerate(idx)})
    return np.stack([rows[i] for i in range(len(items))])


def evaluate(segmenter, sequences, every: int = 1, max_frames: Optional[int] = None):
    """`adapt.mvss.evaluate.evaluate_run` of every sequence; data-parallel: each rank scores its share of
    the sequences (the network is the same on every rank) and the per-image scores are gathered in
    sequence order, so the means are those of one process."""
    from adapt.mvss.evaluate import evaluate_run

    if _CURRENT is None:
        return evaluate_run(segmenter, sequences, every, max_frames)
    from mvss_geo.metrics import mean_scores
    from mvss_geo.seg_eval import EvalResult

    parts = map_sequences(lambda i: evaluate_run(segmenter, [sequences[i]], every, max_frames),
                          [len(s) for s in sequences])
    per = [s for p in parts for s in p.per_image]
    seconds = sum(p.seconds_per_frame * len(p.per_image) for p in parts) / len(per)
    return EvalResult(mean_scores(per), per, [n for p in parts for n in p.names], seconds,
                      [d for p in parts for d in p.per_sequence])
