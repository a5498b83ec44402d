"""Networks, preprocessing, checkpoints (round trip, wrong config), training (resume determinism, NaN)."""
import logging

import numpy as np
import pytest
import torch

import adapt.train_seg as train_seg
from adapt.checkpoint import load_network, load_segmenter, read_checkpoint, save_checkpoint
from adapt.networks import build_network
from adapt.preprocess import PIXEL_MEAN_RGB, frame_to_tensors, frames_to_batch
from adapt.segmenter import Segmenter
from adapt.train_seg import SegSamples, TrainConfig, export_weights, train_segmentation
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame
from seg_helpers import box_scene

torch.set_num_threads(1)


@pytest.mark.parametrize("name,size", [("small", (40, 24)), ("ucn", (32, 24))])
def test_network_output_shape_and_norm(name, size):
    torch.manual_seed(0)
    net = build_network(name)
    assert net.config_name == name
    w, h = size
    out = net(torch.randn(2, 3, h, w), torch.randn(2, 3, h, w))
    assert out.shape == (2, 64, h, w)
    assert torch.allclose(out.norm(dim=1), torch.ones(2, h, w), atol=1e-4)
    if name == "small":
        assert 3e5 < net.num_parameters < 1e6


def test_unknown_network_is_a_config_error():
    with pytest.raises(ConfigError, match="small"):
        build_network("resnet9000")


def test_frame_to_tensors_scales_K_and_masks_invalid_depth():
    f = box_scene(64, 48)
    f.depth_m[:2, :] = 0  # rows 0-1 -> row 0 after halving
    t = frame_to_tensors(f, (32, 24))
    assert t["rgb"].shape == (3, 24, 32) and t["xyz"].shape == (3, 24, 32) and t["valid"].shape == (24, 32)
    assert not t["valid"][0].any() and t["valid"][1:].all()
    assert t["K"][0, 0] == pytest.approx(30.0) and t["K"][0, 2] == pytest.approx(15.5)
    # back-projection with the scaled K: x = (u - cx) z / fx at pixel (u=0, v=5)
    z = float(t["xyz"][2, 5, 0])
    assert float(t["xyz"][0, 5, 0]) == pytest.approx((0 - 15.5) * z / 30.0, rel=1e-5)
    assert float(t["rgb"][0, 5, 0]) == pytest.approx(120 / 255 - PIXEL_MEAN_RGB[0], abs=1e-5)
    assert set(torch.unique(t["labels"]).tolist()) == {0, 1, 2}
    b = frames_to_batch([f, box_scene(64, 48, name="f1")], (32, 24))
    assert b["rgb"].shape == (2, 3, 24, 32) and b["labels"].shape == (2, 24, 32)


def test_segmenter_handles_no_depth_and_returns_full_resolution():
    torch.manual_seed(0)
    seg = Segmenter(build_network("small"), size=(32, 24))
    f = box_scene(64, 48)
    nodepth = RGBDFrame(rgb=f.rgb, depth_m=np.zeros_like(f.depth_m), K=f.K, name="nodepth")
    lab = seg.segment(nodepth)
    assert lab.shape == (48, 64) and lab.dtype == np.int32 and (lab == 0).all()
    assert seg.embed([f, f]).shape == (2, 64, 24, 32)


def _samples(n=4):
    return SegSamples.from_frames([box_scene(40, 32, boxes=((4 + i, 14 + i, 5, 15), (20, 34, 16, 28)), name=f"f{i}",
                                             seed=i) for i in range(n)], (40, 32))


def test_checkpoint_round_trip_and_wrong_config(tmp_path):
    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 24))
    p = save_checkpoint(tmp_path / "a.pt", net, size=(40, 32), clustering={"kappa": 15.0}, meta={"why": "test"})
    net2 = load_network(p)
    assert net2.config_name == "small" and net2.config_options == net.config_options
    for (k, v), v2 in zip(net.state_dict().items(), net2.state_dict().values()):
        assert torch.equal(v, v2), k
    seg = load_segmenter(p)
    assert seg.size == (40, 32) and seg.clustering.kappa == 15.0
    with pytest.raises(ConfigError, match=r"'small'.*'ucn'|'ucn'.*'small'"):
        load_network(p, build_network("ucn"))
    with pytest.raises(ConfigError, match="widths"):
        load_network(p, build_network("small"))  # same name, other options


def test_nonfinite_weights_are_never_saved(tmp_path):
    net = build_network("small", widths=(8, 16, 16, 24))
    with torch.no_grad():
        next(net.parameters())[0].fill_(float("nan"))
    with pytest.raises(ConfigError, match="non-finite"):
        save_checkpoint(tmp_path / "bad.pt", net)
    assert not (tmp_path / "bad.pt").exists()


def test_resume_is_deterministic(tmp_path):
    samples = _samples()
    cfg = TrainConfig(steps=4, batch_size=2, checkpoint_every=2, log_every=0, lr=1e-3)
    torch.manual_seed(0)
    full = build_network("small", widths=(8, 16, 16, 24))
    init = {k: v.clone() for k, v in full.state_dict().items()}
    train_segmentation(full, samples, cfg, out=tmp_path / "full.pt", progress=False)

    part = build_network("small", widths=(8, 16, 16, 24))
    part.load_state_dict(init)
    train_segmentation(part, samples, cfg, out=tmp_path / "part.pt", progress=False, until=2)  # "interrupted"
    assert read_checkpoint(tmp_path / "part.pt")["training"]["step"] == 2
    # a resumed call with another learning rate (say, --lr forgotten) is refused and changes nothing
    before = (tmp_path / "part.pt").read_bytes()
    with pytest.raises(ConfigError, match=r"lr \(checkpoint: 0.001, now: 0.0005\)"):
        train_segmentation(build_network("small", widths=(8, 16, 16, 24)), samples,
                           TrainConfig(**{**cfg.to_dict(), "lr": 5e-4}), out=tmp_path / "part.pt", resume=True,
                           progress=False)
    assert (tmp_path / "part.pt").read_bytes() == before
    resumed = build_network("small", widths=(8, 16, 16, 24))
    r = train_segmentation(resumed, samples, cfg, out=tmp_path / "part.pt", resume=True, progress=False)
    assert r.steps_done == 2
    for (k, v), v2 in zip(full.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(v, v2, atol=1e-6), k
    w = export_weights(tmp_path / "part.pt", tmp_path / "w.pt")
    assert read_checkpoint(w)["training"] is None and w.stat().st_size < (tmp_path / "part.pt").stat().st_size
    with pytest.raises(ConfigError, match="training state"):
        train_segmentation(build_network("small", widths=(8, 16, 16, 24)), samples, cfg, out=w, resume=True,
                           progress=False)


def test_nan_loss_skips_the_step_with_a_warning(tmp_path, monkeypatch, caplog):
    samples = _samples(2)
    real = train_seg.ucn_losses
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        intra, inter = real(*a, **k)
        if calls["n"] == 1:
            return intra * float("nan"), inter
        return intra, inter

    monkeypatch.setattr(train_seg, "ucn_losses", flaky)
    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 24))
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with caplog.at_level(logging.WARNING):
        r = train_segmentation(net, samples, TrainConfig(steps=1, batch_size=2, log_every=0), out=tmp_path / "n.pt",
                               progress=False)
    assert r.skipped_steps == 1 and "non-finite" in caplog.text
    for k, v in net.state_dict().items():
        assert torch.equal(v, before[k]), k  # untouched, and the checkpoint is finite
    load_network(tmp_path / "n.pt")
    # always NaN: stops with an error after max_bad_steps, last good weights kept
    monkeypatch.setattr(train_seg, "ucn_losses", lambda *a, **k: tuple(x * float("nan") for x in real(*a, **k)))
    with pytest.raises(train_seg.TrainingError):
        train_segmentation(net, samples, TrainConfig(steps=10, batch_size=2, log_every=0, max_bad_steps=3),
                           out=tmp_path / "m.pt", progress=False)
    load_network(tmp_path / "m.pt")


def test_training_reduces_the_loss():
    samples = _samples()
    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 24))
    r = train_segmentation(net, samples, TrainConfig(steps=30, batch_size=2, lr=3e-3, log_every=0, augment=False),
                           progress=False)
    assert np.mean(r.losses[-5:]) < 0.7 * np.mean(r.losses[:5])


def test_tune_clustering_and_store_the_choice(tmp_path):
    from adapt.checkpoint import set_checkpoint_clustering
    from adapt.train_seg import tune_clustering

    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 24))
    seg = Segmenter(net, size=(40, 32), num_seeds=20, max_shift_pixels=500)
    frames = [box_scene(40, 32, name=f"v{i}", seed=i) for i in range(2)]
    grid = [{"kappa": 20.0}, {"kappa": 10.0, "merge_dist": 0.1}]
    best, table = tune_clustering(seg, frames, grid)
    assert len(table) == 2 and best in [t[0] for t in table]
    assert best["num_seeds"] == 20  # options not in the grid are kept
    assert best == max(table, key=lambda t: t[1])[0]
    p = save_checkpoint(tmp_path / "c.pt", net, size=(40, 32), training={"step": 3})
    set_checkpoint_clustering(p, best, note={"tuned": True})
    ck = read_checkpoint(p)
    assert ck["segmenter"]["clustering"] == best and ck["training"] == {"step": 3} and ck["meta"]["tuned"]
