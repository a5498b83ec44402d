"""Geometric segmenter on a tiny hand-made scene, Segmenter edge cases, and a CLI smoke test."""
import numpy as np
import pytest

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometric_segmenter import GeometricSegmenter
from mvss_geo.metrics import segmentation_prf
from seg_helpers import box_scene


def test_geometric_segmenter_finds_the_boxes():
    f = box_scene(64, 48)
    lab = GeometricSegmenter(stride=1, min_points=10).segment(f)
    assert lab.shape == (48, 64) and lab.dtype == np.int32
    assert lab.max() == 2
    assert segmentation_prf(f.labels, lab).overlap_f > 0.95


@pytest.mark.parametrize("case", ["empty_table", "no_depth", "single_object"])
def test_geometric_segmenter_bad_inputs(case):
    boxes = {"empty_table": (), "no_depth": (), "single_object": ((20, 40, 10, 30),)}[case]
    f = box_scene(64, 48, boxes=boxes)
    if case == "no_depth":
        f = RGBDFrame(rgb=f.rgb, depth_m=np.zeros_like(f.depth_m), K=f.K)
    lab = GeometricSegmenter(stride=2, min_points=5).segment(f)
    assert lab.shape == (48, 64)
    assert lab.max() == (1 if case == "single_object" else 0)


def test_cli_smoke(tmp_path, capsys):
    pytest.importorskip("mvss_geo.synth")
    from adapt.cli import main
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    root = tmp_path / "target"
    write_dataset(root, SynthConfig.for_domain("target"), scenes=1, frames=2, seed=0, size=(64, 48))
    ck, w = tmp_path / "ck.pt", tmp_path / "w.pt"
    assert main(["pretrain", "--domain", "target", "--data", str(root), "--steps", "2", "--batch-size", "2",
                 "--size", "32x24", "--out", str(ck), "--export", str(w)]) == 0
    assert main(["segment", str(root / "scenes" / "scene_0000" / "kinect"), "--weights", str(w),
                 "--out", str(tmp_path / "seg")]) == 0
    assert sorted(p.name for p in (tmp_path / "seg" / "labels").iterdir()) == ["0000.png", "0001.png"]
    assert (tmp_path / "seg" / "overlay" / "0001.png").is_file()
    assert main(["eval-seg", str(root), "--split", "heldout", "--weights", str(w)]) == 0
    assert main(["eval-seg", str(root), "--split", "adapt", "--method", "geometric"]) == 0
    out = capsys.readouterr().out
    assert "Overlap F" in out and "| geometric |" in out
    # a checkpoint that is not one, and a split that does not exist: clear errors, exit code 1
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert main(["eval-seg", str(root), "--weights", str(tmp_path / "junk.pt")]) == 1
    assert main(["eval-seg", str(root), "--split", "nope", "--method", "geometric"]) == 1
    assert "junk.pt" in capsys.readouterr().err
