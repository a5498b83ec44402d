"""Replay against forgetting: a few labelled pretrain-domain images trained alongside each MVSS step.

The pretrained network was trained on the synthetic `pretrain` domain with UCN's losses. Adapting it
to one video with pseudo-labels moves it away from what it knew; replaying a small batch of that
domain's rendered, labelled images with the same supervised losses (intra + inter, as pretraining,
with its augmentation) at every step keeps it there. In a share of them (`table_repaint`) the table is
repainted with a random texture (adapt.mvss.repaint): the pretraining domain's tables are plain, a new
scene's table rarely is. This uses labels of the *pretraining* domain only, never of the video adapted
on. Deterministic for (seed, step).
"""
from __future__ import annotations

import functools
from typing import Optional

import numpy as np
import torch

from adapt.losses import sample_cluster_pixels, ucn_losses
from adapt.mvss.repaint import repaint_table, table_region
from adapt.train_seg import TrainConfig, batch_indices, make_batch, render_samples, step_generator


@functools.lru_cache(maxsize=2)
def _pool(scenes: int, views: int, size: tuple[int, int], seed: int):
    """Rendered at twice the network size and area-downsampled (as the pretraining data); kept per process,
    so the rows of one `mvss compare` render it once."""
    return render_samples("pretrain", scenes, views, seed=seed, size=size, render_size=(2 * size[0], 2 * size[1]),
                          progress=False)


class Replay:
    """`scenes` x `views` pretrain-domain frames rendered once at the network size (W, H)."""

    def __init__(self, scenes: int, views: int, size: tuple[int, int], seed: int = 0,
                 table_repaint: float = 0.0) -> None:
        self.samples = _pool(int(scenes), int(views), (int(size[0]), int(size[1])), int(seed))
        self.seed = seed
        self.table_repaint = float(table_repaint)
        self.loss_config = TrainConfig()

    def loss(self, network: torch.nn.Module, step: int, images: int, part: Optional[slice] = None) -> torch.Tensor:
        """UCN's supervised loss (intra + inter, pretraining's weights) on `images` replayed frames.

        part: a block of the step's images (a data-parallel rank's share); then the block's share of the
        loss: the shares of blocks covering the images sum to the loss of all of them, with the same
        augmentation and pixel draws (a zero without gradient for an empty block)."""
        c = self.loss_config
        gen = step_generator(self.seed + 7, step)
        # the whole batch is augmented on every rank: its draws come first from gen, in image order
        batch = make_batch(self.samples, batch_indices(len(self.samples), images, self.seed, step), True, gen)
        if self.table_repaint > 0:
            batch["rgb"] = repaint_batch(batch, self.table_repaint, np.random.default_rng([self.seed, step, 13]))
        device = next(network.parameters()).device
        batch = {k: v.to(device) for k, v in batch.items()}
        if part is None:
            emb, stride = network.forward_strided(batch["rgb"], batch["xyz"])
            intra, inter = ucn_losses(emb, batch["labels"][:, ::stride, ::stride], c.alpha, c.delta, c.max_pixels,
                                      gen)
            return c.intra_weight * intra + c.inter_weight * inter
        if part.start >= part.stop:
            return torch.zeros((), device=device)
        emb, stride = network.forward_strided(batch["rgb"][part], batch["xyz"][part])
        labels = batch["labels"][:, ::stride, ::stride]
        for b in range(part.start):   # the pixel draws of the images before the block (they depend on labels only)
            sample_cluster_pixels(labels[b], c.max_pixels, gen)
        intra, inter = ucn_losses(emb, labels[part], c.alpha, c.delta, c.max_pixels, gen)
        # ucn_losses averages over the images with a labelled pixel: weight the block's mean by its share of them
        labelled = (labels.flatten(1) >= 0).any(dim=1)
        n_all = int(labelled.sum())
        share = float(labelled[part].sum()) / n_all if n_all else 0.0
        return (c.intra_weight * intra + c.inter_weight * inter) * share


def repaint_batch(batch: dict, share: float, rng: np.random.Generator) -> torch.Tensor:
    """The colour of a replay batch with the labelled table of about `share` of its images repainted
    (adapt.mvss.repaint)."""
    rgb = batch["rgb"].clone()
    for b in range(len(rgb)):
        if rng.random() >= share:
            continue
        mask, points = table_region(batch["xyz"][b].numpy().transpose(1, 2, 0), batch["valid"][b].numpy(),
                                    batch["labels"][b].numpy(), batch["K"][b].numpy().astype(np.float64),
                                    seed=int(rng.integers(2**31)))
        rgb[b] = repaint_table(rgb[b], points, mask, rng)
    return rgb
