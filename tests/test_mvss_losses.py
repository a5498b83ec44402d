"""L_mvss and L_dense on hand-made embeddings: aligned pairs give a low loss, swapped pairings a higher one."""
import math

import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

from adapt.mvss.losses import dense_loss, mvss_loss  # noqa: E402

H, W, D = 12, 16, 8


def _labels() -> torch.Tensor:
    lab = torch.zeros(H, W, dtype=torch.long)
    lab[2:6, 2:7] = 1
    lab[6:11, 9:15] = 2
    lab[0, :] = -1  # ignored row
    return lab


def _embed(lab: torch.Tensor, codes: dict[int, int], noise: float = 0.05, seed: int = 0) -> torch.Tensor:
    """Unit embeddings where each label gets the basis vector codes[label] plus a little noise."""
    g = torch.Generator().manual_seed(seed)
    emb = noise * torch.randn(D, H, W, generator=g)
    for k, axis in codes.items():
        emb[axis][lab == k] += 1.0
    return F.normalize(emb, dim=0)


def test_mvss_loss_aligned_low_swapped_high():
    lab = _labels()
    e_r = _embed(lab, {0: 0, 1: 1, 2: 2}, seed=1)
    e_t = _embed(lab, {0: 0, 1: 1, 2: 2}, seed=2)
    aligned = mvss_loss(e_r, e_t, lab, lab)
    swapped_t = _embed(lab, {0: 0, 1: 2, 2: 1}, seed=2)  # the other view's objects swapped
    swapped = mvss_loss(e_r, swapped_t, lab, lab)
    assert aligned < swapped
    # tau = 0.5, perfect alignment: each anchor has logit 1/tau = 2 for its positive and 0 for the 4
    # other (orthogonal) means (other object of both views, both backgrounds); eq. 5 sums both directions
    expected = 2 * math.log(1 + 4 * math.exp(-2.0))
    assert aligned.item() == pytest.approx(expected, abs=0.02)


def test_mvss_loss_gradient_and_empty():
    lab = _labels()
    e_r = _embed(lab, {0: 0, 1: 1, 2: 2}).requires_grad_(True)
    e_t = _embed(lab, {0: 0, 1: 2, 2: 1}, seed=3)
    mvss_loss(e_r, e_t, lab, lab).backward()
    assert e_r.grad is not None and e_r.grad.abs().sum() > 0
    none = torch.where(lab > 0, torch.full_like(lab, -1), lab)  # no pair left
    z = mvss_loss(e_r, e_t, none, none)
    assert z.item() == 0.0 and z.requires_grad


def test_dense_loss_aligned_low_swapped_high_and_reproducible():
    lab = _labels()
    e_r = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.3, seed=1)
    e_t = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.3, seed=2)
    g = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    aligned = dense_loss(e_r, e_t, lab, lab, generator=g())
    again = dense_loss(e_r, e_t, lab, lab, generator=g())
    assert aligned.item() == again.item()
    swapped_t = _embed(lab, {0: 0, 1: 2, 2: 1}, noise=0.3, seed=2)
    swapped = dense_loss(e_r, swapped_t, lab, lab, generator=g())
    assert aligned < swapped


def test_dense_loss_skips_objects_without_hard_pixels():
    lab = _labels()
    e = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.0)  # every pixel equals its prototype: no hard anchor
    assert dense_loss(e, e, lab, lab).item() == 0.0


def test_mvss_loss_backgrounds_are_negatives_only():
    lab = _labels()
    e_r = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.0)
    e_t = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.0)
    # 2 object pairs = 4 anchors, each: positive logit 2, 4 orthogonal others (2 objects, 2 backgrounds); / K = 2
    assert mvss_loss(e_r, e_t, lab, lab).item() == pytest.approx(2 * math.log(1 + 4 * math.exp(-2.0)), abs=1e-4)


def test_dense_loss_background_anchors_pull_the_background_together():
    lab = _labels()
    e = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.0)
    noisy_bg = _embed(lab, {0: 0, 1: 1, 2: 2}, noise=0.4, seed=4)
    e = torch.where(lab == 0, noisy_bg, e).requires_grad_(True)  # objects exact, background spread
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    assert dense_loss(e, e.detach(), lab, lab, generator=g()).item() == 0.0  # objects only: no hard anchor
    loss = dense_loss(e, e.detach(), lab, lab, generator=g(), background_anchors=True)
    assert loss.item() > 0
    loss.backward()
    grad = e.grad.abs().sum(0)
    assert grad[lab == 0].sum() > 0 and grad[lab > 0].sum() == 0  # only background anchors carry gradient
