"""UCN's metric-learning losses on unit-norm pixel embeddings (REFERENCE.md section 1).

Labels: 0 = background/table (a cluster of its own), 1..K-1 objects, -1 = ignore.
Per image, at most `max_pixels` random pixels of each cluster are used (drawn
with the given torch Generator, so a seeded run is reproducible). The batch loss
is the mean over the images that have at least one cluster (images with no
labelled pixel add nothing; a batch with none gives a zero that still carries a
gradient path).

Cosine distance: d(x, y) = (1 - x . y) / 2, in [0, 1].
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F


def sample_cluster_pixels(
    labels: torch.Tensor, max_pixels: int = 1000, generator: Optional[torch.Generator] = None
) -> list[tuple[int, torch.Tensor]]:
    """For one HxW label image: [(label, flat pixel indices)] per cluster (label >= 0), at most `max_pixels` each.

    Clusters are listed in increasing label order.
    """
    flat = labels.reshape(-1)
    out = []
    for k in torch.unique(flat[flat >= 0]).tolist():
        idx = torch.nonzero(flat == k, as_tuple=False).squeeze(1)
        if max_pixels and idx.numel() > max_pixels:
            perm = torch.randperm(idx.numel(), generator=generator, device="cpu")[:max_pixels]
            idx = idx[perm.to(idx.device)]
        out.append((int(k), idx))
    return out


def cluster_means(
    emb: torch.Tensor, labels: torch.Tensor, max_pixels: int = 1000, generator: Optional[torch.Generator] = None
) -> tuple[list[torch.Tensor], torch.Tensor]:
    """One image: emb CxHxW, labels HxW -> ([N_k x C sampled embeddings per cluster], K x C unit means)."""
    C = emb.shape[0]
    X = emb.reshape(C, -1).t()
    samples = [X[idx] for _, idx in sample_cluster_pixels(labels, max_pixels, generator)]
    if not samples:
        return [], emb.new_zeros((0, C))
    mu = torch.stack([F.normalize(s.mean(dim=0), p=2, dim=0) for s in samples])
    return samples, mu


def _intra_one(samples: list[torch.Tensor], mu: torch.Tensor, alpha: float) -> torch.Tensor:
    K = len(samples)
    total = mu.new_zeros(())
    for k, s in enumerate(samples):
        d = (1.0 - s @ mu[k]) / 2.0
        active = d > alpha
        n_k = int(active.sum())
        total = total + (d[active] ** 2).sum() / max(n_k, 50)
    return total / K


def _inter_one(mu: torch.Tensor, delta: float) -> torch.Tensor:
    K = mu.shape[0]
    if K < 2:
        return mu.new_zeros(()) + 0.0 * mu.sum()
    D = (1.0 - mu @ mu.t()) / 2.0
    off = ~torch.eye(K, dtype=torch.bool, device=mu.device)
    hinge = torch.clamp(delta - D[off], min=0.0) ** 2
    # REFERENCE.md: sum over ordered pairs k != l, divided by K(K-1)/2 (= twice the mean over unordered pairs)
    return hinge.sum() / (K * (K - 1) / 2.0)


def _batched(emb: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    if emb.dim() == 3:
        emb, labels = emb.unsqueeze(0), labels.unsqueeze(0)
    if emb.dim() != 4 or labels.shape != (emb.shape[0],) + emb.shape[2:]:
        raise ValueError(f"embeddings {tuple(emb.shape)} (BxCxHxW) and labels {tuple(labels.shape)} (BxHxW) do not fit")
    return emb, labels


def _mean_over_images(emb, labels, max_pixels, generator, per_image) -> torch.Tensor:
    """Mean of `per_image(samples, mu)` over the images of a batch that have at least one cluster."""
    emb, labels = _batched(emb, labels)
    losses = []
    for b in range(emb.shape[0]):
        samples, mu = cluster_means(emb[b], labels[b], max_pixels, generator)
        if samples:
            losses.append(per_image(samples, mu))
    if not losses:
        return 0.0 * emb.sum()
    return torch.stack(losses).mean()


def intra_cluster_loss(
    emb: torch.Tensor,
    labels: torch.Tensor,
    alpha: float = 0.02,
    max_pixels: int = 1000,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """UCN intra-cluster loss.

    Per image: mu_k = normalize(mean of the sampled x_i of cluster k),
    d_i = (1 - x_i . mu_k) / 2, L = (1/K) sum_k sum_{i in k, d_i > alpha} d_i^2 / max(N_k, 50)
    with N_k the number of sampled pixels of cluster k with d_i > alpha.

    Args:
        emb: BxCxHxW (or CxHxW) unit-norm embeddings.
        labels: BxHxW (or HxW) long, -1 ignored.
    Returns:
        scalar tensor, mean over images with at least one cluster.
    """
    return _mean_over_images(emb, labels, max_pixels, generator, lambda samples, mu: _intra_one(samples, mu, alpha))


def inter_cluster_loss(
    emb: torch.Tensor,
    labels: torch.Tensor,
    delta: float = 0.5,
    max_pixels: int = 1000,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """UCN inter-cluster loss: sum_{k != l} max(0, delta - D_kl)^2 / (K(K-1)/2), D_kl = (1 - mu_k . mu_l) / 2.

    Same shapes and sampling as `intra_cluster_loss`; images with fewer than two clusters give 0.
    """
    return _mean_over_images(emb, labels, max_pixels, generator, lambda samples, mu: _inter_one(mu, delta))


def ucn_losses(
    emb: torch.Tensor,
    labels: torch.Tensor,
    alpha: float = 0.02,
    delta: float = 0.5,
    max_pixels: int = 1000,
    generator: Optional[torch.Generator] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(intra, inter) from one shared pixel sample per image (what the trainer uses; cheaper than two calls)."""
    emb, labels = _batched(emb, labels)
    intra, inter = [], []
    for b in range(emb.shape[0]):
        samples, mu = cluster_means(emb[b], labels[b], max_pixels, generator)
        if samples:
            intra.append(_intra_one(samples, mu, alpha))
            inter.append(_inter_one(mu, delta))
    if not intra:
        zero = 0.0 * emb.sum()
        return zero, zero
    return torch.stack(intra).mean(), torch.stack(inter).mean()
