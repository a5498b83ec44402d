"""Losses on hand-made embeddings and mean-shift clustering on planted clusters."""
import math

import numpy as np

import pytest
import torch
import torch.nn.functional as F

from adapt.clustering import farthest_point_seeds, mean_shift_cluster, merge_seeds
from adapt.losses import inter_cluster_loss, intra_cluster_loss, ucn_losses


def _planted(H=24, W=32, noise=0.0, seed=0):
    lab = torch.zeros(H, W, dtype=torch.long)
    lab[2:10, 3:12] = 1
    lab[12:22, 15:30] = 2
    lab[3:9, 20:28] = 3
    means = torch.eye(64)[:4]  # orthogonal: D_kl = 0.5 for every pair
    emb = means[lab].permute(2, 0, 1)
    if noise:
        g = torch.Generator().manual_seed(seed)
        emb = F.normalize(emb + noise * torch.randn(emb.shape, generator=g), dim=0)
    return emb, lab


def test_perfectly_separated_clusters_give_zero_losses():
    emb, lab = _planted()
    assert intra_cluster_loss(emb[None], lab[None]).item() == 0.0
    assert inter_cluster_loss(emb[None], lab[None]).item() == 0.0


def test_intra_loss_value_by_hand():
    # cluster 0: 60 pixels at e0, 40 at a unit vector with cos 0.5 to e0 (d = 0.25 to e0).
    x = torch.zeros(64, 1, 100)
    x[0, 0, :60] = 1.0
    x[0, 0, 60:] = 0.5
    x[1, 0, 60:] = math.sqrt(0.75)
    lab = torch.zeros(1, 100, dtype=torch.long)
    mu = F.normalize(x[:, 0, :].mean(dim=1), dim=0)
    d = (1 - x[:, 0, :].t() @ mu) / 2
    active = d > 0.02
    expected = (d[active] ** 2).sum() / max(int(active.sum()), 50)
    got = intra_cluster_loss(x, lab)
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)
    assert got.item() > 0


def test_inter_loss_value_by_hand_and_ignore_label():
    # two clusters whose means coincide: D = 0, loss = 2 * 0.5^2 / 1 = 0.5 (ordered pairs / (K(K-1)/2))
    emb = torch.zeros(64, 2, 2)
    emb[0] = 1.0
    lab = torch.tensor([[0, 0], [1, -1]])
    assert inter_cluster_loss(emb, lab).item() == pytest.approx(0.5)
    intra, inter = ucn_losses(emb, lab)
    assert intra.item() == 0.0 and inter.item() == pytest.approx(0.5)
    # all ignored: zero, with a gradient path
    e = emb.clone().requires_grad_(True)
    z = intra_cluster_loss(e, torch.full((2, 2), -1))
    z.backward()
    assert z.item() == 0.0 and e.grad is not None


def test_pixel_sampling_uses_the_generator():
    emb, lab = _planted(noise=0.3)
    a = intra_cluster_loss(emb, lab, max_pixels=10, generator=torch.Generator().manual_seed(1))
    b = intra_cluster_loss(emb, lab, max_pixels=10, generator=torch.Generator().manual_seed(1))
    c = intra_cluster_loss(emb, lab, max_pixels=10, generator=torch.Generator().manual_seed(2))
    assert a.item() == b.item() and a.item() != c.item()


def test_mean_shift_recovers_planted_clusters():
    emb, lab = _planted(noise=0.05)
    out = mean_shift_cluster(emb, torch.ones(lab.shape, dtype=torch.bool))
    assert out.shape == lab.shape and out.dtype == torch.long
    assert (out[lab == 0] == 0).all()  # the largest cluster is background
    found = [torch.unique(out[lab == k]).tolist() for k in (1, 2, 3)]
    assert all(len(f) == 1 and f[0] > 0 for f in found) and len({f[0] for f in found}) == 3
    assert set(torch.unique(out).tolist()) == {0, 1, 2, 3}
    assert torch.equal(out, mean_shift_cluster(emb, None))  # deterministic


def test_clusters_without_depth_are_dropped_and_no_depth_gives_background():
    emb, lab = _planted(noise=0.02)
    valid = torch.ones(lab.shape, dtype=torch.bool)
    valid[lab == 3] = False
    out = mean_shift_cluster(emb, valid)
    assert (out[lab == 3] == 0).all() and len(torch.unique(out)) == 3
    assert (mean_shift_cluster(emb, torch.zeros_like(valid)) == 0).all()


def test_single_object_and_empty_table():
    emb, lab = _planted()
    one = torch.eye(64)[(lab == 2).long()].permute(2, 0, 1)
    out = mean_shift_cluster(one, None)
    assert set(torch.unique(out).tolist()) == {0, 1} and (out[lab == 2] == 1).all()
    flat = torch.eye(64)[torch.zeros_like(lab)].permute(2, 0, 1)
    assert (mean_shift_cluster(flat, None) == 0).all()


def test_seed_helpers():
    X = torch.eye(8)[[0, 0, 1, 1, 2]]
    idx = farthest_point_seeds(X, 3, torch.Generator().manual_seed(0))
    assert sorted(set(X[idx].argmax(1).tolist())) == [0, 1, 2]
    Z = F.normalize(torch.tensor([[1.0, 0.0], [1.0, 0.01], [0.0, 1.0]]), dim=1)
    assert merge_seeds(Z, 0.04).tolist() == [0, 0, 1]


def test_drop_low_valid_equals_clustering_with_the_valid_share():
    from adapt.clustering import drop_low_valid, mean_shift_cluster

    gen = torch.Generator().manual_seed(0)
    dropped = 0
    for t in range(10):
        centres = torch.nn.functional.normalize(torch.randn(5, 4, generator=gen), dim=1)
        blocks = torch.randint(0, 5, (6, 8), generator=gen).repeat_interleave(3, 0).repeat_interleave(3, 1)
        emb = centres[blocks].permute(2, 0, 1) + 0.05 * torch.randn(4, 18, 24, generator=gen)
        valid = torch.rand(18, 24, generator=gen) > 0.25 * (blocks % 3)
        raw = mean_shift_cluster(emb, valid, kappa=20, min_valid_fraction=0.0, min_pixels=3, seed=t)
        for share in (0.5, 0.8):
            direct = mean_shift_cluster(emb, valid, kappa=20, min_valid_fraction=share, min_pixels=3, seed=t)
            assert torch.equal(drop_low_valid(raw, valid, share), direct)
            dropped += int(raw.max() - direct.max())
    assert dropped > 0  # the filter acted


def test_tune_scores_equal_clustering_with_each_option():
    """The tune shifts once per kappa and cuts once per merge distance: its scores are those of clustering
    with every option of the grid directly."""
    from adapt.clustering import mean_shift_cluster
    from adapt.train_seg import TUNE_GRID, clustering_scores
    from mvss_geo.metrics import segmentation_prf

    gen = torch.Generator().manual_seed(1)
    items = []
    for t in range(3):
        centres = torch.nn.functional.normalize(torch.randn(5, 4, generator=gen), dim=1)
        blocks = torch.randint(0, 5, (6, 8), generator=gen).repeat_interleave(3, 0).repeat_interleave(3, 1)
        emb = centres[blocks].permute(2, 0, 1) + 0.15 * torch.randn(4, 18, 24, generator=gen)
        valid = torch.rand(18, 24, generator=gen) > 0.25 * (blocks % 3)
        items.append((blocks.numpy().astype(np.int32), emb, valid))
    base = {"kappa": 20.0, "num_seeds": 20, "iters": 10, "merge_dist": 0.04, "min_valid_fraction": 0.8,
            "min_pixels": 3, "max_shift_pixels": 2000, "seed": 0}
    scores = clustering_scores(base, items)
    assert scores.shape == (3, len(TUNE_GRID), 2)
    for g, opts in enumerate(TUNE_GRID):
        for i, (lab, emb, valid) in enumerate(items):
            direct = mean_shift_cluster(emb, valid, **{**base, **opts}).numpy().astype(np.int32)
            assert scores[i, g, 0] == segmentation_prf(lab, direct).overlap_f
    assert len({round(float(s), 6) for s in scores[:, :, 0].ravel()}) > 3  # the options differ
