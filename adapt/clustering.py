"""Mean-shift clustering of unit-norm pixel embeddings with a von Mises-Fisher kernel (UCN inference).

Steps (REFERENCE.md section 1), vectorised in torch:
1. take up to `max_shift_pixels` pixels at random (all when fewer) as the data of the shift;
2. pick `num_seeds` seeds among them by farthest-point sampling in cosine distance
   d(x, y) = (1 - x . y) / 2;
3. `iters` mean-shift steps of the seeds z <- normalize(sum_j exp(kappa z . x_j) x_j)
   (the data points stay fixed);
4. merge seeds closer than `merge_dist` (connected components of the seed graph);
5. every pixel (all of them, not only the sample) takes the label of its nearest seed;
6. the largest cluster becomes background 0; clusters with fewer than `min_pixels`
   pixels or whose share of valid-depth pixels is below `min_valid_fraction` are
   folded into the background; the rest are numbered 1..N by decreasing size.

The published UCN shifts every pixel on a GPU; the subsample (step 1) is what
keeps this under a few tens of milliseconds on a CPU.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn.functional as F


def farthest_point_seeds(X: torch.Tensor, num_seeds: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Indices of `num_seeds` rows of unit-norm X (N x C) chosen by farthest-point sampling in cosine distance.

    The first seed is drawn at random with `generator`; fewer seeds are returned when N < num_seeds.
    """
    n = X.shape[0]
    m = min(int(num_seeds), n)
    idx = torch.empty(m, dtype=torch.long)
    first = int(torch.randint(n, (1,), generator=generator)) if n else 0
    idx[0] = first
    min_d = (1.0 - X @ X[first]) / 2.0
    for s in range(1, m):
        nxt = int(torch.argmax(min_d))
        idx[s] = nxt
        min_d = torch.minimum(min_d, (1.0 - X @ X[nxt]) / 2.0)
    return idx


def shift_seeds(X: torch.Tensor, Z: torch.Tensor, kappa: float = 20.0, iters: int = 10) -> torch.Tensor:
    """`iters` vMF mean-shift steps of the seeds Z (M x C) over the fixed data X (N x C)."""
    for _ in range(int(iters)):
        # exp(kappa (z.x - 1)): the constant factor exp(-kappa) cancels in the normalisation
        W = torch.exp(kappa * (Z @ X.t() - 1.0))
        Z = F.normalize(W @ X, p=2, dim=1)
    return Z


def merge_seeds(Z: torch.Tensor, merge_dist: float = 0.04) -> torch.Tensor:
    """Connected components of the graph linking seeds with cosine distance <= merge_dist -> M labels 0..K-1."""
    m = Z.shape[0]
    A = (1.0 - Z @ Z.t()) / 2.0 <= merge_dist
    lab = torch.arange(m)
    big = torch.full((m, m), m, dtype=torch.long)
    for _ in range(m):  # min-label propagation; converges in at most diameter steps
        new = torch.where(A, lab.unsqueeze(0).expand(m, m), big).min(dim=1).values
        if torch.equal(new, lab):
            break
        lab = new
    return torch.unique(lab, return_inverse=True)[1]


@dataclass
class ShiftedSeeds:
    """Steps 1-3 and the nearest seed of every pixel (step 5 before the merge): all that a merge distance
    does not change, so that several merge distances can cut one shift (`cut_seeds`)."""

    seeds: torch.Tensor     # M x C shifted seeds
    nearest: torch.Tensor   # H*W long: the nearest seed of every pixel (-1: non-finite embedding)


def shift_pixels(emb: torch.Tensor, kappa: float = 20.0, num_seeds: int = 100, iters: int = 10,
                 max_shift_pixels: int = 2000, seed: int = 0) -> Optional[ShiftedSeeds]:
    """Steps 1-3 of `mean_shift_cluster` and each pixel's nearest seed; None when no embedding is finite.
    Runs on the CPU wherever `emb` is (the same labels whichever device embedded the image)."""
    C, H, W = emb.shape
    n = H * W
    X = emb.detach().cpu().reshape(C, n).t().float()
    finite = torch.isfinite(X).all(dim=1)
    X = F.normalize(torch.where(finite.unsqueeze(1), X, torch.zeros_like(X)), p=2, dim=1)
    gen = torch.Generator().manual_seed(int(seed))
    pool = torch.nonzero(finite, as_tuple=False).squeeze(1)
    if pool.numel() == 0:
        return None
    if pool.numel() > max_shift_pixels:
        pool = pool[torch.randperm(pool.numel(), generator=gen)[:max_shift_pixels]]
    Xs = X[pool]
    Z = shift_seeds(Xs, Xs[farthest_point_seeds(Xs, num_seeds, gen)], kappa, iters)
    nearest = torch.empty(n, dtype=torch.long)
    for s in range(0, n, 65536):  # in chunks to bound memory at full resolution
        nearest[s:s + 65536] = torch.argmax(X[s:s + 65536] @ Z.t(), dim=1)
    nearest[~finite] = -1
    return ShiftedSeeds(Z, nearest)


def cut_seeds(shifted: Optional[ShiftedSeeds], shape: tuple[int, int], valid: Optional[torch.Tensor] = None,
              merge_dist: float = 0.04, min_valid_fraction: float = 0.8,
              min_pixels: Optional[int] = None) -> torch.Tensor:
    """Steps 4-6 of `mean_shift_cluster` on the seeds of `shift_pixels` -> H x W long labels."""
    H, W = shape
    n = H * W
    if shifted is None:
        return torch.zeros(H, W, dtype=torch.long)
    valid_flat = torch.ones(n, dtype=torch.bool) if valid is None else valid.reshape(n).bool().cpu()
    if min_pixels is None:
        min_pixels = max(5, int(round(5e-4 * n)))
    seed_label = merge_seeds(shifted.seeds, merge_dist)
    labels = torch.where(shifted.nearest >= 0, seed_label[shifted.nearest.clamp(min=0)], shifted.nearest)
    return relabel_clusters(labels, valid_flat, min_valid_fraction, min_pixels).reshape(H, W)


def mean_shift_cluster(
    emb: torch.Tensor,
    valid: Optional[torch.Tensor] = None,
    kappa: float = 20.0,
    num_seeds: int = 100,
    iters: int = 10,
    merge_dist: float = 0.04,
    min_valid_fraction: float = 0.8,
    min_pixels: Optional[int] = None,
    max_shift_pixels: int = 2000,
    seed: int = 0,
) -> torch.Tensor:
    """Cluster one embedding image into objects.

    Args:
        emb: CxHxW unit-norm embeddings (normalised again here, defensively).
        valid: HxW bool valid-depth mask (None: all valid).
        kappa, num_seeds, iters, merge_dist: the mean-shift parameters (UCN: 20, 100, 10, 2*alpha = 0.04).
        min_valid_fraction: clusters with a smaller share of valid-depth pixels are dropped (UCN: 0.8).
        min_pixels: clusters smaller than this are dropped (None: 0.05 % of the image, at least 5).
        max_shift_pixels: size of the random pixel sample the seeds are chosen from and shifted over.
        seed: seeds the pixel sample and the first seed (same input, same output).
    Returns:
        HxW long labels: 0 background, 1..N objects by decreasing size.
    """
    shifted = shift_pixels(emb, kappa, num_seeds, iters, max_shift_pixels, seed)
    return cut_seeds(shifted, tuple(emb.shape[1:]), valid, merge_dist, min_valid_fraction, min_pixels)


def relabel_clusters(
    labels: torch.Tensor, valid: torch.Tensor, min_valid_fraction: float = 0.8, min_pixels: int = 0,
    largest_is_background: bool = True,
) -> torch.Tensor:
    """Flat cluster ids (>= 0; -1 = no cluster) -> 0 for the largest cluster (unless `largest_is_background`
    is False) and the dropped ones, 1..N by size."""
    out = torch.zeros_like(labels)
    ok = labels >= 0
    if not bool(ok.any()):
        return out
    ids, inverse, counts = torch.unique(labels[ok], return_inverse=True, return_counts=True)
    valid_counts = torch.zeros(len(ids), dtype=torch.long).index_add_(0, inverse, valid[ok].long())
    frac = valid_counts.float() / counts.float()
    keep = (frac >= min_valid_fraction) & (counts >= min_pixels)
    if largest_is_background:
        keep[torch.argmax(counts)] = False
    order = sorted(torch.nonzero(keep).squeeze(1).tolist(), key=lambda i: (-int(counts[i]), i))
    new_id = torch.zeros(len(ids), dtype=torch.long)
    for rank, i in enumerate(order, start=1):
        new_id[i] = rank
    out[ok] = new_id[inverse]
    return out


def drop_low_valid(labels: torch.Tensor, valid: torch.Tensor, min_valid_fraction: float) -> torch.Tensor:
    """Objects (labels >= 1) of `mean_shift_cluster(..., min_valid_fraction=0)` whose share of valid-depth
    pixels is below `min_valid_fraction` -> 0, the rest renumbered 1..N by size: the same labels as
    clustering with `min_valid_fraction` directly, without shifting the seeds again."""
    objects = torch.where(labels > 0, labels, torch.full_like(labels, -1)).reshape(-1)
    return relabel_clusters(objects, valid.reshape(-1).bool(), min_valid_fraction,
                            largest_is_background=False).reshape(labels.shape)
