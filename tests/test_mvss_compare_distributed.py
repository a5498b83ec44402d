"""`mvss compare` on 2 local CPU processes (gloo, env:// rendezvous): a tiny benchmark's rows (adapted
data-parallel, scored split over the ranks) have the numbers of one process with the same global batch and
seed, also when a rank is killed in a row and the comparison is started again (finished rows are kept)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from adapt.checkpoint import read_checkpoint  # noqa: E402
from adapt.cli import main  # noqa: E402
from distributed_helpers import launch  # noqa: E402

TIMEOUT_S = 300
#: 2 adapt scenes (one per rank) and 1 held-out scene (rank 0 scores it, rank 1 nothing); rows pretrained,
#: supervised, mvss-gt (gap 3, stopped after half its steps to score the learning curve), mvss-gt-paper (one
#: pair per step: adapted by rank 0 alone) and mvss-gt-gap2; a global batch of 3 pairs (2 + 1 per rank), replay on
ARGS = ["compare", "--curve", "1", "--adapt-scenes", "2", "--heldout-scenes", "1", "--frames", "8", "--render-size", "64", "48",
        "--poses", "gt", "--default-pose", "gt", "--gap", "3", "--gaps", "3,2", "--no-ablation",
        "--ate-poses", "rgbd", "--eval-every", "4", "--max-pairs", "2", "--adapt-option", "pairs_per_step=3",
        "--adapt-option", "replay_images=3", "--adapt-option", "replay_scenes=1", "--threads", "1", "--no-progress",
        # one pass of the schedule: the weight tolerance below is for its few steps (fit passes under
        # data-parallel training: tests/test_mvss_distributed.py)
        "--adapt-option", "fit_passes=1"]

#: rank 1 exits (as if killed) in the second step of the gap-2 row when `die` is set
WORKER = r"""
import os, sys
if {die!r} and os.environ["RANK"] == "1":
    from adapt.mvss.trainer import MVSSTrainer
    step = MVSSTrainer.train_step

    def dying(self, *a, **kw):
        if self.config.gap == 2 and self.step_index == 1:
            os._exit(9)
        return step(self, *a, **kw)

    MVSSTrainer.train_step = dying
from adapt.cli import main
sys.exit(main({argv!r}))
"""


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    from adapt.checkpoint import save_checkpoint
    from adapt.networks import build_network
    from conftest import tiny_pretrained_state
    from mvss_geo.synth import SynthConfig, render_sequence

    net = build_network("small", widths=(8, 16, 16, 16))
    net.load_state_dict(tiny_pretrained_state(render_sequence(SynthConfig.for_domain("target"), 5, 6, (64, 48)),
                                              (64, 48)))
    path = tmp_path_factory.mktemp("weights") / "tiny.pt"
    save_checkpoint(path, net, (64, 48), {"num_seeds": 30, "max_shift_pixels": 1000})
    return str(path)


def _rows(out: Path) -> dict:
    return {r["name"]: r for r in json.loads((out / "report.json").read_text())["rows"]}


def test_two_process_compare_has_the_one_process_numbers_and_resumes_after_a_killed_rank(weights, tmp_path):
    argv = ARGS + ["--weights", weights, "--supervised-weights", weights]
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(argv + ["--out", str(one)]) == 0
    saved = {p.name: p.stat().st_mtime_ns for p in (one / "rows").glob("*.json")}
    assert main(argv + ["--out", str(one)]) == 0   # one process, started again: every row is read back
    assert saved == {p.name: p.stat().st_mtime_ns for p in (one / "rows").glob("*.json")} and len(saved) == 5
    code = WORKER.format(die=True, argv=argv + ["--out", str(two)])
    assert launch(code, 2, TIMEOUT_S, may_fail=True)[1] == 9
    finished = {p.name: p.stat().st_mtime_ns for p in (two / "rows").glob("*.json")}
    assert sorted(finished) == ["mvss-gt-paper.json", "mvss-gt.json", "pretrained.json", "supervised.json"]
    assert not (two / "report.json").exists()
    launch(WORKER.format(die=False, argv=argv + ["--out", str(two)]), 2, TIMEOUT_S)
    # the rows finished before the kill were read back, not run again
    assert all((two / "rows" / n).stat().st_mtime_ns == t for n, t in finished.items())

    r1, r2 = _rows(one), _rows(two)
    assert list(r1) == list(r2) == ["pretrained", "supervised", "mvss-gt", "mvss-gt-paper", "mvss-gt-gap2"]
    assert r1["mvss-gt"]["heldout_scenes"] != r1["pretrained"]["heldout_scenes"]   # adapting changed the scores
    for name in r1:
        for split in ("adapted_scenes", "heldout_scenes"):
            assert r2[name][split] == pytest.approx(r1[name][split], rel=1e-4, abs=1e-3), (name, split)
        assert r2[name].get("ate_m") == r1[name].get("ate_m")
        assert r2[name]["overlays"] == [p.replace(str(one), str(two)) for p in r1[name]["overlays"]]
    assert [p["steps"] for p in r1["mvss-gt"]["curve"]] == [3, 6]
    for a, b in zip(r1["mvss-gt"]["curve"], r2["mvss-gt"]["curve"]):
        assert b["heldout_scenes"] == pytest.approx(a["heldout_scenes"], rel=1e-4, abs=1e-3)
    for name in ("mvss-gt", "mvss-gt-paper", "mvss-gt-gap2"):
        a, b = r1[name]["run"], r2[name]["run"]
        for key in ("steps", "pairs", "trained", "skipped_pose", "skipped_no_match", "matched_total"):
            assert a[key] == b[key], (name, key)
        assert a["steps"] >= 4
        w1, w2 = (read_checkpoint(d / "runs" / name / "checkpoint.pt")["state_dict"] for d in (one, two))
        for k in w1:
            assert torch.allclose(w1[k], w2[k], rtol=1e-4, atol=1e-6), (name, k)
    # the ATE-only table: each rank tracked one scene
    t1, t2 = (json.loads((d / "report.json").read_text())["ate_only"] for d in (one, two))
    assert [t["pose"] for t in t1] == [t["pose"] for t in t2] == ["rgbd"]
    for a, b in zip(t1, t2):   # Open3D's reductions are not bit-reproducible run to run
        assert b["ate_m"] == pytest.approx(a["ate_m"], rel=1e-3) and b["reliable_share"] == a["reliable_share"]
    assert (two / "report.md").is_file() and len(list((two / "overlays").rglob("*.png"))) == 15
