"""The multi-view losses of MVSS (paper section III-D, REFERENCE.md section 3).

Both take the two views' per-pixel embeddings (D x H x W, unit norm, the
output of `adapt.networks`) and the associated pseudo-labels of
`mvss_geo.association.associate`: 0 background, k = 1..K the k-th matched
object pair (the same k in both views), -1 ignore.

- `mvss_loss`: NT-Xent over object mean embeddings (paper eqs. 4-5). The 2K
  object means of both views are the anchors; the positive of an anchor is the
  same object's mean in the other view; the denominator runs over all other
  means of both views, the two background means included (as the published code).
  Normalised as the paper: (1/K) sum over pairs of (L_{r,t} + L_{t,r}).
- `dense_loss`: ReCo-style pixel-to-region contrast (paper eqs. 6-7). For each
  matched object, the prototype is the mean of its pixels over both views;
  `n_anchors` anchors are drawn (with replacement) from its "hard" pixels
  (cosine similarity to the prototype below 0.99); each anchor is contrasted
  against the prototype and `n_negatives` pixels of other segments (segment
  drawn uniformly among the others, background included, then a pixel within
  it; one set per object shared by its anchors: the expectation of ReCo's per-anchor sets at a
  twentieth of the cost), cross-entropy with temperature tau. As in ReCo, prototype and negatives
  are keys without gradient; the anchors carry it.

Published code vs paper (ma-wenxuan/MVSS, `compute_reco_loss`): the code also uses the background as an
anchor segment of L_dense; `background_anchors` switches this on (off = the paper's text). Without a
background anchor nothing pulls the background's pixels together: it spreads in embedding space and
mean shift cuts the table into large false objects.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F


def _flatten(emb: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """D x H x W, H x W -> (P x D features, P labels) of the non-ignored pixels."""
    if emb.dim() != 3 or labels.shape != emb.shape[1:]:
        raise ValueError(f"embeddings must be DxHxW and labels HxW, got {tuple(emb.shape)} and {tuple(labels.shape)}")
    feats = emb.flatten(1).t()
    lab = labels.reshape(-1).long()
    keep = lab >= 0
    return feats[keep], lab[keep]


def segment_means(feats: torch.Tensor, labels: torch.Tensor, n_segments: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean feature of each label 0..n_segments-1: (n_segments x D means, n_segments counts)."""
    sums = feats.new_zeros(n_segments, feats.shape[1]).index_add_(0, labels, feats)
    counts = torch.bincount(labels, minlength=n_segments).to(feats.dtype)
    return sums / counts.clamp(min=1)[:, None], counts


def mvss_loss(
    emb_r: torch.Tensor, emb_t: torch.Tensor, labels_r: torch.Tensor, labels_t: torch.Tensor, tau: float = 0.5,
) -> torch.Tensor:
    """L_mvss, NT-Xent over the object means of both views (paper eqs. 4-5).

    Args:
        emb_r, emb_t: D x H x W embeddings of the reference and target views.
        labels_r, labels_t: H x W int pseudo-labels (0 background, 1..K pairs, -1 ignore).
    Returns:
        Scalar loss; 0 (still attached to the graph) when no pair is present in both views.
    """
    fr, lr = _flatten(emb_r, labels_r)
    ft, lt = _flatten(emb_t, labels_t)
    n = int(max(lr.max().item() if lr.numel() else 0, lt.max().item() if lt.numel() else 0)) + 1
    mean_r, cnt_r = segment_means(fr, lr, n)
    mean_t, cnt_t = segment_means(ft, lt, n)
    pairs = torch.nonzero((cnt_r[1:] > 0) & (cnt_t[1:] > 0)).flatten() + 1
    k = len(pairs)
    if k == 0:
        return emb_r.sum() * 0.0 + emb_t.sum() * 0.0
    z = [mean_r[pairs], mean_t[pairs]]            # the backgrounds are negatives only
    z += [mean_r[:1]] if cnt_r[0] > 0 else []
    z += [mean_t[:1]] if cnt_t[0] > 0 else []
    z = F.normalize(torch.cat(z), dim=1)
    logits = z @ z.t() / tau
    logits = logits.masked_fill(torch.eye(len(z), dtype=torch.bool, device=z.device), float("-inf"))
    m = len(pairs)
    anchors = torch.arange(2 * m, device=z.device)
    positives = torch.cat([torch.arange(m, 2 * m, device=z.device), torch.arange(m, device=z.device)])
    return F.cross_entropy(logits[anchors], positives, reduction="sum") / k


def dense_loss(
    emb_r: torch.Tensor,
    emb_t: torch.Tensor,
    labels_r: torch.Tensor,
    labels_t: torch.Tensor,
    tau: float = 0.5,
    n_anchors: int = 256,
    n_negatives: int = 256,
    hard_threshold: float = 0.99,
    generator: Optional[torch.Generator] = None,
    background_anchors: bool = False,
) -> torch.Tensor:
    """L_dense, pixel-to-region contrast over the matched objects (paper eqs. 6-7).

    Args as `mvss_loss`, plus the sample sizes, the hard-anchor threshold and a
    torch.Generator for the sampling (reproducible runs).
    background_anchors: the background (label 0) is an anchor segment too: its hard pixels are
        pulled to the background prototype and pushed from the objects (the published code's
        `compute_reco_loss` loops over every segment, background included). False: objects only.
    Returns:
        Scalar loss averaged over the objects that have hard pixels; 0 when none has.
    """
    fr, lr = _flatten(emb_r, labels_r)
    ft, lt = _flatten(emb_t, labels_t)
    feats, lab = torch.cat([fr, ft]), torch.cat([lr, lt])
    zero = emb_r.sum() * 0.0 + emb_t.sum() * 0.0
    if lab.numel() == 0:
        return zero
    n = int(lab.max().item()) + 1
    with torch.no_grad():
        keys_all = F.normalize(feats.detach(), dim=1)          # P x D, detached keys
        protos, counts = segment_means(keys_all, lab, n)
        protos = F.normalize(protos, dim=1)
        sim_to_own = (keys_all * protos[lab]).sum(1)
        order = torch.argsort(lab, stable=True)                  # pixels grouped by segment
        starts = torch.cumsum(counts.long(), 0) - counts.long()
    present = torch.nonzero(counts > 0).flatten()
    losses = []
    for obj in (present if background_anchors else present[present >= 1]).tolist():
        others = present[present != obj]
        members = order[starts[obj]: starts[obj] + int(counts[obj])]
        hard = members[sim_to_own[members] < hard_threshold]
        if len(hard) == 0 or len(others) == 0:
            continue
        anchor_idx = hard[torch.randint(len(hard), (n_anchors,), generator=generator)]
        with torch.no_grad():
            # a segment uniformly among the others, then a pixel uniformly within it
            seg = others[torch.randint(len(others), (n_negatives,), generator=generator)]
            u = torch.rand((n_negatives,), generator=generator).to(counts.device)
            pos = starts[seg] + (u * counts[seg]).long().clamp(max=counts[seg].long() - 1)
            negatives = keys_all[order[pos]]                        # N x D
        anchors = F.normalize(feats[anchor_idx], dim=1)
        positive = anchors @ protos[obj]                             # A
        negative = anchors @ negatives.t()                           # A x N
        logits = torch.cat([positive[:, None], negative], 1) / tau
        losses.append(F.cross_entropy(logits, torch.zeros(n_anchors, dtype=torch.long, device=logits.device)))
    return torch.stack(losses).mean() if losses else zero
