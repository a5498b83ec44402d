"""Data-parallel adaptation: 2 local CPU processes (gloo, env:// rendezvous) on two tiny rendered scenes
train the weights one process trains with the same global batch and seed (replay of pretrain-domain
images on, as the default recipe, and off), also when a rank is killed and both restart from the
checkpoint."""
from __future__ import annotations

import contextlib
import copy
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from adapt.checkpoint import read_checkpoint  # noqa: E402
from adapt.mvss.config import AdaptConfig  # noqa: E402
from adapt.mvss.distributed import DataParallel, assign_sequences  # noqa: E402
from adapt.mvss.trainer import adapt, read_log  # noqa: E402
from distributed_helpers import launch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZE = (64, 48)
#: 2 scenes x 7 pairs, a global batch of 3 (2 + 1 per rank), cached pseudo-labels of a frozen teacher,
#: 3 replayed images per step (2 + 1 per rank) from a pool of 4
CONFIG = dict(pose="gt", gap=3, dense_anchors=32, dense_negatives=32, pseudo_labels="network", pairs_per_step=3,
              replay_images=3, replay_scenes=1,
              warmup_steps=2, steps=4, checkpoint_every=2, seed=3)
TIMEOUT_S = 240

WORKER = r"""
import os, sys, torch
sys.path.insert(0, {tests!r})
import test_mvss_distributed as t
t.worker({out!r}, {state!r}, {scenes!r}, {die_at!r}, {changes!r})
"""


def _scenes():
    from mvss_geo.synth import SynthConfig, render_sequence

    scenes = [render_sequence(SynthConfig.for_domain("target"), seed=s, frames=10, size=SIZE) for s in (1, 2)]
    for i in (4, 5):   # 4 of its pairs have no pose: uneven loads, and a step where rank 1 trains nothing
        scenes[1].frames[i].T_world_cam = np.full((4, 4), np.nan)
    return scenes


def _segmenter(state):
    from adapt.networks import build_network
    from adapt.segmenter import Segmenter

    net = build_network("small", widths=(8, 16, 16, 16))
    net.load_state_dict(copy.deepcopy(state))
    return Segmenter(net, size=SIZE, max_shift_pixels=1000, num_seeds=30)


def worker(out: str, state_path: str, scenes_path: str, die_at: int, changes: dict) -> None:
    """One rank (run in a subprocess with WORLD_SIZE/RANK/MASTER_* set): adapt both scenes into `out`;
    rank 1 dies (os._exit, as if killed) when it reaches step `die_at` (-1: never); `changes`: to CONFIG."""
    from adapt.mvss import distributed
    from adapt.mvss.trainer import MVSSTrainer

    torch.set_num_threads(1)
    dp = distributed.init_from_env("cpu")
    if die_at >= 0 and dp.rank == 1:
        step = MVSSTrainer.train_step

        def dying(self, *a, **kw):
            if self.step_index == die_at:
                os._exit(9)
            return step(self, *a, **kw)

        MVSSTrainer.train_step = dying
    try:
        scenes = pickle.loads(Path(scenes_path).read_bytes())
        adapt(scenes, _segmenter(torch.load(state_path)), AdaptConfig(**{**CONFIG, **changes}), out_dir=Path(out))
    finally:
        distributed.shutdown()


def _launch(out: Path, state_path: Path, die_at: int = -1, changes: dict | None = None,
            may_fail: bool = False) -> list[int]:
    """Start 2 ranks as torchrun would; return their exit codes (see distributed_helpers.launch)."""
    code = WORKER.format(tests=str(ROOT / "tests"), out=str(out), state=str(state_path),
                         scenes=str(state_path.parent / "scenes.pkl"), die_at=die_at, changes=changes or {})
    return launch(code, 2, TIMEOUT_S, may_fail=may_fail or die_at >= 0)


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    from conftest import tiny_pretrained_state

    state = tiny_pretrained_state(_scenes()[0], SIZE)
    path = tmp_path_factory.mktemp("pretrained") / "state.pt"
    torch.save(state, path)
    (path.parent / "scenes.pkl").write_bytes(pickle.dumps(_scenes()))
    return path


def _weights(path: Path) -> dict:
    return read_checkpoint(path / "checkpoint.pt")["state_dict"]


def _strip(recs):
    return [{k: v for k, v in r.items() if k not in ("seconds", "losses", "total")} for r in recs]


def test_two_processes_train_the_single_process_weights_and_resume_after_a_killed_rank(pretrained, tmp_path):
    one = tmp_path / "one"
    res = adapt(_scenes(), _segmenter(torch.load(pretrained)), AdaptConfig(**CONFIG), out_dir=one)
    assert res.trained >= 4
    # rank 1 is killed in step 3 (after the checkpoint of step 2); both ranks restart from the checkpoint
    two = tmp_path / "two"
    codes = _launch(two, pretrained, die_at=3)
    assert codes[1] == 9
    assert read_checkpoint(two / "checkpoint.pt")["training"]["step"] == 2
    _launch(two, pretrained)
    w1, w2 = _weights(one), _weights(two)
    start = torch.load(pretrained)
    assert any(not torch.equal(w1[k], start[k]) for k in w1)                       # it trained
    for k in w1:
        # Adam turns float-level differences of near-zero gradients into differences far below one step
        # (lr 1e-3): 5e-5 absolute
        assert torch.allclose(w1[k], w2[k], rtol=1e-4, atol=5e-5), (k, (w1[k] - w2[k]).abs().max())
    # rank 0 wrote the whole step: every pair of the global batch, in schedule order, and the same losses
    r1, r2 = read_log(one / "log.jsonl"), read_log(two / "log.jsonl")
    assert _strip(r1) == _strip(r2) and all(len(r["pairs"]) == 3 for r in r2)
    trained = [[int("skipped" not in p) for p in r["pairs"]] for r in r2]
    assert any(sum(t[:2]) != 2 * t[2] for t in trained)        # some step's ranks train unequal pair counts
    assert any(t[2] == 0 and sum(t[:2]) > 0 for t in trained)  # and rank 1 trains none while rank 0 does
    assert all("replay" in r["losses"] for r in r1 if r["total"] is not None)
    for a, b in zip(r1, r2):
        assert (a["total"] is None) == (b["total"] is None)
        if a["total"] is not None:
            assert b["total"] == pytest.approx(a["total"], rel=1e-4)
            assert b["losses"] == pytest.approx(a["losses"], rel=1e-4)
    s1, s2 = (json.loads((d / "summary.json").read_text()) for d in (one, two))
    for key in ("steps", "pairs", "trained", "skipped_pose", "skipped_no_match", "matched_total"):
        assert s1[key] == s2[key], key
    # the clustering tune, its views split over the ranks, chooses what one process chooses
    assert s1["clustering"] is not None and s1["clustering"] == s2["clustering"]
    assert s2["clustering_agreement"] == pytest.approx(s1["clustering_agreement"], abs=1e-6)


def test_two_processes_with_per_step_pseudo_labels_match_one_process(pretrained, tmp_path):
    """EMA teacher: the pseudo-labels are clusters of each step's full-size embeddings (no cache); no replay."""
    changes = {"teacher": "ema", "ema_momentum": 0.5, "checkpoint_every": 0, "replay_images": 0}
    adapt(pickle.loads((pretrained.parent / "scenes.pkl").read_bytes()), _segmenter(torch.load(pretrained)),
          AdaptConfig(**{**CONFIG, **changes}), out_dir=tmp_path / "one")
    _launch(tmp_path / "two", pretrained, changes=changes)
    w1, w2 = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    for k in w1:
        # Adam turns float-level differences of near-zero gradients into differences far below one step
        # (lr 1e-3): 5e-5 absolute
        assert torch.allclose(w1[k], w2[k], rtol=1e-4, atol=5e-5), (k, (w1[k] - w2[k]).abs().max())
    assert _strip(read_log(tmp_path / "one" / "log.jsonl")) == _strip(read_log(tmp_path / "two" / "log.jsonl"))


def _close_adam_moments(o1: dict, o2: dict) -> None:
    """The optimisers' first and second moments agree: the averaged gradients match, their scale included
    (Adam's step alone would not show a gradient scaled by a constant)."""
    assert o1["state"].keys() == o2["state"].keys()
    for i, st in o1["state"].items():
        for key in ("exp_avg", "exp_avg_sq"):
            a, b = st[key], o2["state"][i][key]
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-5 * float(a.abs().max())), (i, key)


SFM = {"pose": "sfm", "checkpoint_every": 0}


@pytest.mark.parametrize("changes", [
    {**SFM, "pose_options": {"size": [64, 48], "self_train_steps": 2}, "steps": 3},
    # no pair passes the forward-backward check: L_pose alone steps the pose network, the segmenter keeps
    # its weights (no replay), and the run ends without a trained pair (an error on every rank)
    {**SFM, "pose_options": {"size": [64, 48], "max_translation_m": 1e-12, "max_rotation_rad": 1e-12},
     "steps": 2, "replay_images": 0}], ids=["joint", "no-pair-trained"])
def test_two_processes_train_the_sfm_pose_network_as_one_process(pretrained, tmp_path, changes):
    """--pose sfm: the pose network (outside DDP) self-trains on the first sequence on rank 0, its gradients
    are averaged over the ranks, and L_pose (over every scheduled pair) steps it also when no pair is trained."""
    from adapt.mvss.trainer import NothingTrainedError
    from adapt.mvss.sfm import SfMPairPoses

    trains = changes["pose_options"].get("self_train_steps") is not None
    scenes = pickle.loads((pretrained.parent / "scenes.pkl").read_bytes())
    with contextlib.nullcontext() if trains else pytest.raises(NothingTrainedError):
        adapt(scenes, _segmenter(torch.load(pretrained)), AdaptConfig(**{**CONFIG, **changes}), out_dir=tmp_path / "one")
    codes = _launch(tmp_path / "two", pretrained, changes=changes, may_fail=not trains)
    assert codes == ([0, 0] if trains else [1, 1])
    c1, c2 = (read_checkpoint(tmp_path / d / "checkpoint.pt") for d in ("one", "two"))
    p1, p2 = (c["training"]["poses"]["net"] for c in (c1, c2))
    untrained = SfMPairPoses(options={"size": [64, 48]}).net.state_dict()   # same seed
    assert any(not torch.equal(p1[k], untrained[k]) for k in p1)          # the pose network trained
    start = torch.load(pretrained)
    assert trains == any(not torch.equal(c1["state_dict"][k], start[k]) for k in start)
    for w1, w2 in ((c1["state_dict"], c2["state_dict"]), (p1, p2)):
        for k in w1:   # Adam's normalised steps of near-zero gradients amplify float rounding: atol 1e-5
            assert torch.allclose(w1[k], w2[k], rtol=1e-4, atol=1e-5), k
    _close_adam_moments(c1["training"]["optimizer"], c2["training"]["optimizer"])
    r1, r2 = read_log(tmp_path / "one" / "log.jsonl"), read_log(tmp_path / "two" / "log.jsonl")
    assert _strip(r1) == _strip(r2) and all("pose" in r["losses"] for r in r2)
    assert trains == any("skipped" not in p for r in r2 for p in r["pairs"])
    for a, b in zip(r1, r2):
        assert b["total"] == pytest.approx(a["total"], rel=1e-4)
        assert b["losses"] == pytest.approx(a["losses"], rel=1e-4)


@pytest.mark.parametrize("world", [2, 4])
def test_replay_shares_of_the_rank_blocks_sum_to_the_one_process_loss_and_gradient(world):
    """3 replayed images over 2 ranks (2 + 1) and over 4 (one rank without an image)."""
    import dataclasses

    from adapt.mvss.replay import Replay
    from adapt.networks import build_network

    torch.manual_seed(0)
    net = build_network("small", widths=(8, 16, 16, 16))
    replay = Replay(1, 4, SIZE, seed=3, table_repaint=0.5)   # repaint on, for some of the images
    # few pixels per cluster: every cluster draws, so a block must repeat the draws of the images before it
    replay.loss_config = dataclasses.replace(replay.loss_config, max_pixels=40)

    def gradients(loss):
        net.zero_grad(set_to_none=True)
        loss.backward()
        return [p.grad.clone() for p in net.parameters()]

    full = replay.loss(net, 5, 3)
    expected = gradients(full)
    blocks = [DataParallel(r, world, r, torch.device("cpu"), "gloo").block(3) for r in range(world)]
    shares = [replay.loss(net, 5, 3, b) for b in blocks]
    assert float(sum(shares).detach()) == pytest.approx(float(full.detach()), rel=1e-5)
    even = [float(full.detach()) * len(range(3)[b]) / 3 for b in blocks]   # the images' losses differ
    assert any(float(s.detach()) != pytest.approx(e) for s, e in zip(shares, even))
    for g, e in zip(gradients(sum(s for s in shares if s.requires_grad)), expected):
        assert torch.allclose(g, e, rtol=1e-4, atol=1e-5 * float(e.abs().max())), (g - e).abs().max()


def test_work_split_is_balanced():
    assert assign_sequences({0: 100, 1: 10, 2: 90, 3: 20}, 2) == [{0, 1}, {2, 3}]
    assert assign_sequences({0: 5}, 2) == [{0}, set()]
    blocks = [DataParallel(r, 3, r, torch.device("cpu"), "gloo").block(7) for r in range(3)]
    assert [(b.start, b.stop) for b in blocks] == [(0, 3), (3, 5), (5, 7)]


def test_single_process_makes_no_process_group(monkeypatch):
    from adapt.mvss import distributed
    from mvss_geo.errors import ConfigError

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert distributed.init_from_env() is None and distributed.is_writer()
    assert not torch.distributed.is_initialized()
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ConfigError, match="RANK 2 outside WORLD_SIZE 2"):
        distributed.init_from_env()
    with pytest.raises(ConfigError, match="pairs_per_step"):
        distributed.check_supported(AdaptConfig(pairs_per_step=1), 2)
    distributed.check_supported(AdaptConfig(), 2)   # the default recipe (replay on) runs data-parallel
