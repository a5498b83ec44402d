"""Supervised training of an embedding network with UCN's losses (pretraining and the supervised upper bound).

    samples = SegSamples.from_frames(frames, size=(160, 120))   # labelled RGBDFrames, cached at network size
    net = build_network("small")
    result = train_segmentation(net, samples, TrainConfig(steps=3000), out="runs/seg.pt")

Determinism: every random choice of step s (batch, augmentation, loss pixel
sample) comes from a generator seeded with (seed, s), so a run resumed from a
checkpoint at step s continues exactly as the uninterrupted run would
(single-threaded CPU kernels; multi-threaded reductions may differ in the last bits).

Robustness: a step whose loss or gradients are not finite is skipped with a
warning (weights untouched); after `max_bad_steps` in a row training stops with
an error. Checkpoints are written atomically and `save_checkpoint` refuses
non-finite weights, so a checkpoint is never poisoned.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional, Union

import numpy as np
import torch

from adapt.checkpoint import read_checkpoint, save_checkpoint
from adapt.losses import ucn_losses
from adapt.networks import EmbeddingNet
from adapt.preprocess import PIXEL_MEAN_RGB, resize_frame_arrays, resize_nearest
from adapt.seg_config import TrainConfig  # noqa: F401 (re-exported: adapt.train_seg.TrainConfig)
from adapt.segmenter import ClusterOptions
from mvss_geo.errors import ConfigError, DataError, MvssError
from mvss_geo.frame import RGBDFrame

log = logging.getLogger(__name__)


class TrainingError(MvssError):
    """Training cannot go on (e.g. the loss stayed non-finite for many steps)."""


# ------------------------------------------------------------------ data
@dataclass
class SegSamples:
    """Labelled training images at network size, held in memory (and cacheable as one .npz).

    rgb: N x H x W x 3 uint8; depth_m: N x H x W float32; K: N x 3 x 3 (of the resized
    images); labels: N x H x W int16 (0 background, objects >= 1, -1 ignore).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    labels: np.ndarray
    names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        return int(self.rgb.shape[2]), int(self.rgb.shape[1])

    @classmethod
    def from_frames(cls, frames: Iterable[RGBDFrame], size: tuple[int, int]) -> "SegSamples":
        rgbs, depths, Ks, labs, names = [], [], [], [], []
        for f in frames:
            if f.labels is None:
                raise DataError(f"{f.name or 'frame'}: training needs ground-truth labels")
            rgb, depth, K = resize_frame_arrays(f, size)
            rgbs.append(rgb)
            depths.append(depth)
            Ks.append(K)
            labs.append(resize_nearest(f.labels, size).astype(np.int16))
            names.append(f.name)
        if not rgbs:
            raise DataError("no training frames")
        return cls(np.stack(rgbs), np.stack(depths), np.stack(Ks), np.stack(labs), names)

    def save(self, path: Union[str, Path]) -> Path:
        import io

        from mvss_geo.io_utils import atomic_write_bytes

        buf = io.BytesIO()
        np.savez(buf, rgb=self.rgb, depth_m=self.depth_m, K=self.K, labels=self.labels, names=np.array(self.names))
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: Union[str, Path]) -> "SegSamples":
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["rgb"], z["depth_m"], z["K"], z["labels"], [str(n) for n in z["names"]])
        except (OSError, KeyError, ValueError) as exc:
            raise DataError(f"{path}: not a training-sample cache: {exc}") from exc

    def concat(self, other: "SegSamples") -> "SegSamples":
        if other.size != self.size:
            raise DataError(f"cannot join samples of size {self.size} and {other.size}")
        return SegSamples(np.concatenate([self.rgb, other.rgb]), np.concatenate([self.depth_m, other.depth_m]),
                          np.concatenate([self.K, other.K]), np.concatenate([self.labels, other.labels]),
                          self.names + other.names)


def backproject_torch(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """B x H x W depth + B x 3 x 3 K -> B x 3 x H x W XYZ (same formula as mvss_geo.geometry.backproject)."""
    B, H, W = depth.shape
    v, u = torch.meshgrid(torch.arange(H, dtype=depth.dtype), torch.arange(W, dtype=depth.dtype), indexing="ij")
    fx, fy = K[:, 0, 0].view(B, 1, 1), K[:, 1, 1].view(B, 1, 1)
    cx, cy = K[:, 0, 2].view(B, 1, 1), K[:, 1, 2].view(B, 1, 1)
    x = (u - cx) * depth / fx
    y = (v - cy) * depth / fy
    return torch.stack([x, y, depth], dim=1)


def make_batch(samples: SegSamples, idx: np.ndarray, augment: bool, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Network inputs + labels of samples `idx`, augmented with `gen` (UCN-style training augmentation)."""
    rgb = torch.from_numpy(samples.rgb[idx].astype(np.float32) / 255.0).permute(0, 3, 1, 2)
    depth = torch.from_numpy(samples.depth_m[idx].astype(np.float32))
    K = torch.from_numpy(samples.K[idx].astype(np.float32))
    labels = torch.from_numpy(samples.labels[idx].astype(np.int64))
    B, _, H, W = rgb.shape
    if augment:
        # colour jitter: brightness, contrast, per-channel gain
        bright = 1.0 + 0.25 * (2 * torch.rand(B, 1, 1, 1, generator=gen) - 1)
        gain = 1.0 + 0.08 * (2 * torch.rand(B, 3, 1, 1, generator=gen) - 1)
        contrast = 1.0 + 0.25 * (2 * torch.rand(B, 1, 1, 1, generator=gen) - 1)
        mean = rgb.mean(dim=(1, 2, 3), keepdim=True)
        rgb = ((rgb - mean) * contrast + mean) * bright * gain
        rgb = (rgb + 0.01 * torch.randn(rgb.shape, generator=gen)).clamp(0, 1)
        # depth noise growing with z^2, and a few elliptic holes
        valid = depth > 0
        sigma = 0.001 + 0.002 * depth ** 2
        depth = torch.where(valid, depth + sigma * torch.randn(depth.shape, generator=gen), depth)
        v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
        for b in range(B):
            for _ in range(int(torch.randint(0, 4, (1,), generator=gen))):
                c = torch.rand(2, generator=gen) * torch.tensor([W, H])
                ax = (0.02 + 0.06 * torch.rand(2, generator=gen)) * W
                inside = ((u - c[0]) / ax[0]) ** 2 + ((v - c[1]) / ax[1]) ** 2 <= 1
                depth[b][inside] = 0.0
        # horizontal flip (K's principal point mirrored)
        flip = torch.rand(B, generator=gen) < 0.5
        if bool(flip.any()):
            rgb[flip] = rgb[flip].flip(-1)
            depth[flip] = depth[flip].flip(-1)
            labels[flip] = labels[flip].flip(-1)
            K = K.clone()
            K[flip, 0, 2] = (W - 1) - K[flip, 0, 2]
    depth = torch.where(depth > 0, depth, torch.zeros_like(depth))
    rgb = rgb - torch.from_numpy(PIXEL_MEAN_RGB).view(1, 3, 1, 1)
    return {"rgb": rgb.contiguous(), "xyz": backproject_torch(depth, K), "valid": depth > 0, "labels": labels,
            "K": K}


def step_generator(seed: int, step: int) -> torch.Generator:
    """The generator of every random choice of training step `step`."""
    return torch.Generator().manual_seed((int(seed) * 1_000_003 + int(step)) % (2**63 - 1))


def batch_indices(n: int, batch_size: int, seed: int, step: int) -> np.ndarray:
    """Sample indices of step `step`: consecutive slices of a per-epoch permutation (deterministic from step)."""
    per_epoch = max(1, n // batch_size)
    epoch, pos = divmod(step, per_epoch)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(int(seed) * 7919 + epoch)).numpy()
    if n < batch_size:
        return np.resize(perm, batch_size)
    return perm[pos * batch_size:(pos + 1) * batch_size]


# --------------------------------------------------------------- training
@dataclass
class TrainResult:
    steps_done: int
    skipped_steps: int
    last_loss: float
    losses: list[float]
    seconds: float
    checkpoint: Optional[Path]


def _lr_at(cfg: TrainConfig, step: int) -> float:
    t = min(1.0, step / max(1, cfg.steps))
    f = cfg.lr_final_fraction
    return cfg.lr * (f + (1 - f) * 0.5 * (1 + math.cos(math.pi * t)))


#: options a resumed run may change: the schedule's length (a run extended or cut short) and bookkeeping
RESUME_MAY_CHANGE = ("steps", "checkpoint_every", "log_every", "max_bad_steps")


def _check_resumed_config(path: Path, saved: Optional[dict], cfg: TrainConfig) -> None:
    """Refuse to resume a run with other training options than it was started with (e.g. a learning rate
    forgotten on the resumed call), which would silently train on with other settings."""
    if not saved:
        return
    now = cfg.to_dict()
    changed = [f"{k} (checkpoint: {saved[k]!r}, now: {now[k]!r})" for k in now
               if k in saved and k not in RESUME_MAY_CHANGE and saved[k] != now[k]]
    if changed:
        raise ConfigError(f"--resume: {path} was trained with other options: {', '.join(changed)}; "
                          f"pass the same ones (only {', '.join(RESUME_MAY_CHANGE)} may change)")


def _finite_grads(network: torch.nn.Module) -> bool:
    return all(p.grad is None or bool(torch.isfinite(p.grad).all()) for p in network.parameters())


def train_segmentation(
    network: EmbeddingNet,
    samples: SegSamples,
    config: TrainConfig = TrainConfig(),
    out: Union[str, Path, None] = None,
    resume: bool = False,
    clustering: ClusterOptions | dict | None = None,
    meta: Optional[dict] = None,
    progress: bool = True,
    until: Optional[int] = None,
) -> TrainResult:
    """Train `network` on `samples` with 10 * intra + 10 * inter (UCN) and Adam.

    Args:
        out: checkpoint path, written every `checkpoint_every` steps and at the end
            (with the training state, so `resume=True` continues from it).
        resume: continue from `out` (its weights, optimizer, step); the config's
            `steps` may be raised to train longer.
        clustering: inference options stored in the checkpoint.
        until: stop after this step (a time-boxed run; resume later), default `config.steps`.
    Returns:
        TrainResult (steps done, skipped steps, loss history).
    """
    from tqdm import tqdm

    cfg = config
    size = samples.size
    params = [p for p in network.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, losses, skipped = 0, [], 0
    out = Path(out) if out is not None else None
    if resume:
        if out is None or not out.is_file():
            raise ConfigError(f"--resume: no checkpoint at {out}")
        from adapt.checkpoint import load_network

        ckpt = read_checkpoint(out)
        if not ckpt.get("training"):
            raise ConfigError(f"{out}: checkpoint has no training state to resume from (weights only)")
        tr = ckpt["training"]
        _check_resumed_config(out, tr.get("config"), cfg)
        load_network(out, network)
        opt.load_state_dict(tr["optimizer"])
        start, losses, skipped = int(tr["step"]), list(tr.get("losses", [])), int(tr.get("skipped", 0))
        if "rng" in tr:
            torch.set_rng_state(tr["rng"])
        if clustering is None:
            clustering = ckpt["segmenter"]["clustering"]
        log.info("resuming %s at step %d of %d", out, start, cfg.steps)

    def save(step: int) -> None:
        if out is None:
            return
        save_checkpoint(out, network, size=size, clustering=clustering, meta=meta, training={
            "step": step, "optimizer": opt.state_dict(), "config": cfg.to_dict(), "losses": losses,
            "skipped": skipped, "rng": torch.get_rng_state(), "num_samples": len(samples),
        })

    network.train()
    t0 = time.time()
    bad_run = 0
    end = cfg.steps if until is None else max(start, min(int(until), cfg.steps))
    bar = tqdm(range(start, end), initial=start, total=cfg.steps, disable=not progress,
               desc=f"train {network.config_name}", dynamic_ncols=True)
    for step in bar:
        gen = step_generator(cfg.seed, step)
        batch = make_batch(samples, batch_indices(len(samples), cfg.batch_size, cfg.seed, step), cfg.augment, gen)
        for g in opt.param_groups:
            g["lr"] = _lr_at(cfg, step)
        if cfg.strided_loss:
            emb, stride = network.forward_strided(batch["rgb"], batch["xyz"])
        else:
            emb, stride = network(batch["rgb"], batch["xyz"]), 1
        labels = batch["labels"][:, ::stride, ::stride]
        intra, inter = ucn_losses(emb, labels, cfg.alpha, cfg.delta, cfg.max_pixels, gen)
        loss = cfg.intra_weight * intra + cfg.inter_weight * inter
        opt.zero_grad(set_to_none=True)
        ok = bool(torch.isfinite(loss))
        if ok:
            loss.backward()
            ok = _finite_grads(network)
        if not ok:
            skipped += 1
            bad_run += 1
            log.warning("step %d: non-finite loss or gradient (loss=%s); step skipped", step, float(loss.detach()))
            opt.zero_grad(set_to_none=True)
            if bad_run >= cfg.max_bad_steps:
                save(step)
                raise TrainingError(f"{bad_run} non-finite steps in a row at step {step}; stopped "
                                    f"(last good weights {'saved to ' + str(out) if out else 'kept'})")
        else:
            bad_run = 0
            opt.step()
            losses.append(float(loss.detach()))
        if progress:
            bar.set_postfix(loss=f"{losses[-1]:.4f}" if losses else "nan", intra=f"{intra.item():.4f}",
                            inter=f"{inter.item():.4f}")
        done = step + 1
        if cfg.log_every and done % cfg.log_every == 0:
            recent = losses[-cfg.log_every:]
            log.info("step %d/%d loss %.4f (mean of last %d) lr %.2e %.1f s", done, cfg.steps,
                     float(np.mean(recent)) if recent else float("nan"), len(recent), _lr_at(cfg, step),
                     time.time() - t0)
        if cfg.checkpoint_every and done % cfg.checkpoint_every == 0 and done < end:
            save(done)
    bar.close()
    save(end)
    network.eval()
    return TrainResult(end - start, skipped, losses[-1] if losses else float("nan"), losses,
                       time.time() - t0, out)


def export_weights(src: Union[str, Path], dst: Union[str, Path], meta: Optional[dict] = None) -> Path:
    """Copy a training checkpoint without its training state (a small file to ship)."""
    from adapt.checkpoint import load_network

    ckpt = read_checkpoint(src)
    net = load_network(src)
    m = dict(ckpt.get("meta", {}))
    if ckpt.get("training"):
        m["trained_steps"] = int(ckpt["training"]["step"])
        m["train_config"] = ckpt["training"].get("config")
    m.update(meta or {})
    seg = ckpt["segmenter"]
    return save_checkpoint(dst, net, size=tuple(seg["size"]), clustering=seg["clustering"], meta=m)


# ------------------------------------------------------------ data sources
def render_samples(domain: str, scenes: int, views: int, seed: int = 0, size: tuple[int, int] = (160, 120),
                   render_size: tuple[int, int] = (320, 240), overrides: Optional[dict] = None,
                   progress: bool = True) -> SegSamples:
    """Render `scenes` x `views` labelled frames of a synthetic domain in memory, resized to `size`.

    Scene seeds are those of `mvss synth --seed seed` (scene ids 0..scenes-1), so the same
    scenes can be written to disk. `render_size` is the ray-casting resolution (rendering
    above the network size and area-downsampling, as the 640x480 evaluation frames are).
    """
    from tqdm import tqdm

    from mvss_geo.datasets.graspnet_writer import scene_seed
    from mvss_geo.synth import SynthConfig, render_scene

    cfg = SynthConfig.for_domain(domain, **(overrides or {}))
    frames = []
    for sid in tqdm(range(scenes), desc=f"render {domain}", unit="scene", disable=not progress):
        for f in render_scene(cfg, scene_seed(seed, domain, sid), frames=views, size=render_size):
            f.name = f"scene_{sid:04d}/{f.name}"
            frames.append(f)
    return SegSamples.from_frames(frames, size)


def dataset_samples(root: Union[str, Path], split: str, size: tuple[int, int] = (160, 120), every: int = 1,
                    max_frames: Optional[int] = None) -> SegSamples:
    """Labelled frames of a split of a GraspNet-layout root (e.g. written by `mvss synth`), resized to `size`."""
    from mvss_geo.seg_eval import iter_frames, split_sequences

    return SegSamples.from_frames(iter_frames(split_sequences(root, split), every, max_frames), size)


#: clustering options tried by `tune_clustering` (UCN's kappa 20 / merge 0.04 / 80 % valid depth first: it wins
#: ties). The valid-depth share matters on sensor-like depth: a dark or shiny object loses much of its depth, and
#: UCN's 80 % rule then drops it as background.
TUNE_GRID = [{"kappa": k, "merge_dist": m, "min_valid_fraction": v}
             for v in (0.8, 0.5) for k in (20.0, 15.0, 10.0) for m in (0.04, 0.1)]


def tune_clustering(segmenter, frames: Iterable[RGBDFrame], grid: Optional[list[dict]] = None) -> tuple[dict, list]:
    """Pick the mean-shift options with the best mean Overlap F on labelled validation frames.

    Use frames of the network's *training* domain (pretrain views for the pretrained
    network, adaptation scenes for the supervised one), never the evaluation split.
    Returns (best options dict, [(options, overlap F, boundary F)] for the whole grid).
    """
    from adapt.preprocess import frames_to_batch

    items = []
    for f in frames:
        b = frames_to_batch([f], segmenter.size)
        items.append((f.labels, segmenter.embed_tensors(b["rgb"], b["xyz"])[0], b["valid"][0]))
    if not items:
        raise DataError("tune_clustering: no validation frames")
    return choose_clustering(segmenter.clustering.to_dict(), items, grid)


def choose_clustering(base: dict, items: list, grid: Optional[list[dict]] = None) -> tuple[dict, list]:
    """The options of `grid` (over `base`) whose mean-shift clusters of the embeddings best match reference
    labels, by mean Overlap F (ties: the earlier option). items: (labels H x W, embeddings C x h x w, valid
    h x w); clusters are resized to the labels' size. Returns (best options, [(options, overlap F,
    boundary F)] for the whole grid)."""
    return best_clustering(base, clustering_scores(base, items, grid), grid)


def clustering_scores(base: dict, items: list, grid: Optional[list[dict]] = None) -> np.ndarray:
    """items x grid options x (Overlap F, Boundary F) of the clusters of each item (see `choose_clustering`)."""
    from adapt.clustering import cut_seeds, drop_low_valid, shift_pixels
    from mvss_geo.metrics import segmentation_prf

    out = np.zeros((len(items), len(grid or TUNE_GRID), 2))
    shifted: dict = {}
    cut: dict = {}
    for g, opts in enumerate(grid or TUNE_GRID):
        full = {**base, **opts}
        # the merge distance and the valid-depth share do not change the shift: shift once per other option set,
        # cut once per merge distance, and filter the cut's clusters by each valid-depth share
        shift_opts = {k: full[k] for k in ("kappa", "num_seeds", "iters", "max_shift_pixels", "seed")}
        key = tuple(sorted(shift_opts.items()))
        if key not in shifted:
            shifted[key] = [shift_pixels(e, **shift_opts) for _, e, _ in items]
        cut_key = (key, full["merge_dist"], full["min_pixels"])
        if cut_key not in cut:
            cut[cut_key] = [cut_seeds(sh, tuple(e.shape[1:]), v, full["merge_dist"], 0.0, full["min_pixels"])
                            for sh, (_, e, v) in zip(shifted[key], items)]
        for i, (c, (lab, _, v)) in enumerate(zip(cut[cut_key], items)):
            s = segmentation_prf(lab, resize_nearest(drop_low_valid(c, v, full["min_valid_fraction"]).numpy()
                                                     .astype(np.int32), (lab.shape[1], lab.shape[0])))
            out[i, g] = s.overlap_f, s.boundary_f
    return out


def best_clustering(base: dict, scores: np.ndarray, grid: Optional[list[dict]] = None) -> tuple[dict, list]:
    """(best options, table) of `choose_clustering` from its per-item `clustering_scores`."""
    table = []
    for g, opts in enumerate(grid or TUNE_GRID):
        table.append(({**base, **opts}, float(np.mean(scores[:, g, 0])), float(np.mean(scores[:, g, 1]))))
        log.info("clustering %s: Overlap F %.3f, Boundary F %.3f", opts, table[-1][1], table[-1][2])
    best = max(range(len(table)), key=lambda i: (table[i][1], -i))
    return table[best][0], table
