"""Geometric segmenter on a tiny hand-made scene, Segmenter edge cases, and a CLI smoke test."""
import numpy as np
import pytest

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometric_segmenter import GeometricSegmenter, join_parts
from mvss_geo.geometry import backproject
from mvss_geo.metrics import segmentation_prf
from seg_helpers import box_scene


def test_geometric_segmenter_finds_the_boxes():
    f = box_scene(64, 48)
    lab = GeometricSegmenter(stride=1, min_points=10).segment(f)
    assert lab.shape == (48, 64) and lab.dtype == np.int32
    assert lab.max() == 2
    assert segmentation_prf(f.labels, lab).overlap_f > 0.95


def _top_down(height: np.ndarray, noise_m: float = 0.001, seed: int = 0) -> RGBDFrame:
    """A camera 0.7 m straight above a table: depth = 0.7 - height (+ Gaussian noise)."""
    h, w = height.shape
    depth = 0.7 - height + np.random.default_rng(seed).normal(0, noise_m, height.shape)
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    return RGBDFrame(rgb=np.zeros((h, w, 3), np.uint8), depth_m=depth.astype(np.float32), K=K)


def test_geometric_segmenter_takes_the_table_not_the_floor_it_stands_on():
    # seen from above: mostly floor 1.5 m away, a table top 0.7 m above it on a third of the view, a box on it
    height = np.zeros((60, 80))
    height[15:50, 15:60] = 0.7
    height[25:35, 30:42] = 0.76
    f = _top_down(height, noise_m=0.001)
    f.depth_m[:] += 0.8
    seg = GeometricSegmenter(stride=1, min_points=10)
    floor = seg.fit_plane(backproject(f.depth_m, f.K).reshape(-1, 3))
    assert abs(floor[3] - 1.5) < 0.02, "the dominant plane is the floor"
    lab = seg.segment(f)
    assert lab.max() == 1 and (lab[25:35, 30:42] == 1).mean() > 0.9 and (lab[lab > 0].size < 200)
    assert seg.table_plane(backproject(f.depth_m, f.K).reshape(-1, 3), floor)[3] < 0.85  # the table, 0.8 m away
    box_only = np.zeros((60, 80))
    box_only[25:35, 30:42] = 0.06
    plain = _top_down(box_only)                     # no table under the box: nothing to look for above
    assert seg.table_plane(backproject(plain.depth_m, plain.K).reshape(-1, 3),
                           seg.fit_plane(backproject(plain.depth_m, plain.K).reshape(-1, 3)))[3] > 0.69


def test_geometric_segmenter_hysteresis_and_concave_interiors():
    yy, xx = np.mgrid[:80, :120]
    height = np.zeros((80, 120))
    r_bowl = np.hypot(yy - 40, xx - 30)
    height[r_bowl < 16] = 0.002                       # a bowl's inner bottom, within the table's noise band
    height[(r_bowl >= 12) & (r_bowl < 16)] = 0.05     # its wall
    r_torus = np.hypot(yy - 40, xx - 90)
    height[(r_torus >= 8) & (r_torus < 12)] = 0.03    # a torus: the table shows through its hole
    ramp = (r_torus >= 12) & (r_torus < 14)           # its outer side, down to
    height[ramp] = 0.03 - 0.01 * (r_torus[ramp] - 12)
    height[(r_torus >= 14) & (r_torus < 16)] = 0.007  # its low outer flank, attached by hysteresis
    height[5:8, 55:63] = 0.007                        # a small low patch attached to nothing: table
    lab = GeometricSegmenter(stride=1, min_points=10).segment(_top_down(height))
    bowl, torus = lab[40, 30 - 14], lab[40, 90 + 11]
    assert bowl > 0 and torus > 0 and bowl != torus
    assert (lab[r_bowl < 10] == bowl).mean() > 0.95   # the bowl's interior joined it
    assert (lab[r_torus < 6] == 0).all()              # the torus hole stayed table
    assert (lab[(r_torus >= 14.5) & (r_torus < 15.5)] == torus).mean() > 0.9
    assert (lab[5:8, 55:63] == 0).all()
    off = GeometricSegmenter(stride=1, min_points=10, grow_sigmas=0).segment(_top_down(height))
    assert (off[(r_torus >= 14.5) & (r_torus < 15.5)] == 0).mean() > 0.9  # a single threshold loses the flank


def test_geometric_segmenter_flat_objects():
    height = np.zeros((80, 120))
    height[30:50, 10:30] = 0.05                       # a box
    height[5:8, 55:63] = 0.007                        # a small low patch: table
    height[45:70, 60:100] = 0.007                     # a book lying flat: a large low patch
    lab = GeometricSegmenter(stride=1, min_points=10).segment(_top_down(height))
    box, book = lab[40, 20], lab[57, 80]
    assert box == 1 and book == 2 and (lab[47:68, 62:98] == book).mean() > 0.85  # noise leaves pin holes
    assert (lab[5:8, 55:63] == 0).all()
    off = GeometricSegmenter(stride=1, min_points=10, flat_min_points_factor=0).segment(_top_down(height))
    assert (off[47:68, 62:98] == 0).mean() > 0.95     # without the rule the book is table


NO_CUTS = dict(jump_ratio=0, off_surface_m=0, crease_max=0)


def test_geometric_segmenter_cuts_a_depth_step_between_touching_boxes():
    height = np.zeros((80, 120))
    height[25:55, 20:60] = 0.060                      # a box, and a lower one pressed against it: their tops
    height[25:55, 60:100] = 0.048                     # 1.2 cm apart in depth, within the link tolerance
    frame = _top_down(height)
    lab = GeometricSegmenter(stride=1, min_points=10).segment(frame)
    left, right = lab[40, 40], lab[40, 80]
    assert left > 0 and right > 0 and left != right
    assert (lab[27:53, 22:58] == left).mean() > 0.95 and (lab[27:53, 62:98] == right).mean() > 0.95
    merged = GeometricSegmenter(stride=1, min_points=10, **NO_CUTS).segment(frame)
    assert merged[40, 40] == merged[40, 80] > 0


def _parts_scene(parts: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels, points and heights of clusters given as 3D points in table coordinates (z up), each in a
    column band of a 10-row image, neighbouring bands touching: (label, N x 3 points) per part."""
    rng = np.random.default_rng(0)
    width = sum(len(p) // 10 for _, p in parts)
    labels = np.zeros((10, width), dtype=np.int32)
    xyz = np.zeros((10, width, 3))
    col = 0
    for lab, pts in parts:
        n = len(pts) // 10
        labels[:, col:col + n] = lab
        xyz[:, col:col + n] = pts[rng.permutation(len(pts))[:10 * n]].reshape(10, n, 3)
        col += n
    return labels, xyz, xyz[..., 2]


def _wall(angles: tuple[float, float], radius: float, top: float, centre=(0.0, 0.0), bottom: float = 0.0):
    """200 points of a vertical cylinder wall over the angle range (degrees), heights bottom..top."""
    a = np.radians(np.linspace(*angles, 200))
    z = np.linspace(bottom, top, 200)[np.random.default_rng(1).permutation(200)]
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), z], axis=1)


def _disc(radius: float, top: float, centre=(0.0, 0.0), bottom: float = 0.0):
    """200 points of a solid cylinder (its top face and side)."""
    rng = np.random.default_rng(2)
    r, a = radius * np.sqrt(rng.uniform(0, 1, 200)), rng.uniform(0, 2 * np.pi, 200)
    return np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), rng.uniform(bottom, top, 200)], axis=1)


def test_join_parts_joins_a_cups_two_walls_and_nothing_else():
    up = np.array([0.0, 0.0, 1.0])
    valid = np.ones((10, 40), dtype=bool)
    # a cup seen from above at an angle: its outer near wall and its inner far wall, one rim circle, one top
    cup = _parts_scene([(1, _wall((180, 360), 0.04, 0.09)), (2, _wall((0, 180), 0.037, 0.09))])
    assert np.unique(join_parts(*cup, valid, up)).tolist() == [1]
    # two cups side by side: together they span twice either one
    pair = _parts_scene([(1, _disc(0.04, 0.09)), (2, _disc(0.04, 0.09, centre=(0.08, 0.0)))])
    assert np.unique(join_parts(*pair, valid, up)).tolist() == [1, 2]
    # a can on a box of the same footprint: the lower one ends where the upper one starts
    stack = _parts_scene([(1, _disc(0.04, 0.1)), (2, _disc(0.04, 0.16, bottom=0.1))])
    assert np.unique(join_parts(*stack, valid, up)).tolist() == [1, 2]
    # a small box in a tray as high as the tray's wall
    tray = _parts_scene([(1, _wall((0, 360), 0.15, 0.06)), (2, _disc(0.03, 0.06, centre=(0.05, 0.0)))])
    assert np.unique(join_parts(*tray, valid, up)).tolist() == [1, 2]
    # the cup's walls apart in the image (a background column between them): not touching, not joined
    labels, xyz, height = cup
    apart = labels.copy()
    apart[:, 19:21] = 0
    assert np.unique(join_parts(apart, xyz, height, valid, up)).tolist() == [0, 1, 2]
    # renumbered by size: the joined cup (40 columns) first, the other cluster (20 columns) second
    three = _parts_scene([(1, _disc(0.04, 0.09, centre=(0.3, 0.0))), (2, _wall((180, 360), 0.04, 0.09)),
                          (3, _wall((0, 180), 0.037, 0.09))])
    out = join_parts(*three, np.ones((10, 60), dtype=bool), up)
    assert out[0, 25] == out[0, 45] == 1 and out[0, 5] == 2


def test_link_geometry_tells_folds_steps_and_surfaces_apart():
    from mvss_geo.geometric_segmenter import _link_geometry
    from mvss_geo.geometry import backproject

    xx = np.mgrid[:80, :120][1]
    v_fold = 0.03 + 0.005 * np.abs(xx - 60)           # two 45-degree wedges leaning into a V at x = 60
    ridge = 0.33 - v_fold                             # the same fold turned up
    step = np.where(xx < 60, 0.06, 0.048)             # two box tops 1.2 cm apart
    for height, fold in ((v_fold, "concave"), (ridge, "convex"), (step, "step")):
        f = _top_down(height, noise_m=0.0)
        concavity, off_surface, jump = _link_geometry(backproject(f.depth_m, f.K), f.depth_m > 0, 0, 1)
        across = concavity[10:70, 59:61]                # the two links beside the apex / the step
        inside = np.s_[10:70, 20:50]
        assert np.abs(concavity[inside]).max() < 0.05 and off_surface[inside].max() < 1e-3
        assert np.abs(jump[inside] - 1).max() < 0.05
        if fold == "concave":
            assert (across > 0.8).all()
        elif fold == "convex":
            assert (across < -0.8).all()
        else:
            assert (jump[10:70, 59] > 2.5).all() and (off_surface[10:70, 59] > 0.01).all()


def test_link_geometry_equals_the_vector_formulas_bit_for_bit():
    """The component-plane implementation against the formulas written on H x W x 3 vectors."""
    from mvss_geo.geometric_segmenter import _link_geometry

    rng = np.random.default_rng(0)
    xyz = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 41), np.linspace(-0.15, 0.15, 31)), -1)
    z = 0.6 + 0.05 * np.sin(9 * xyz[..., 0]) + 0.002 * rng.standard_normal(xyz.shape[:2])
    xyz = np.concatenate([xyz * z[..., None], z[..., None]], -1).astype(np.float32)
    ok = rng.random(z.shape) > 0.1
    for dy, dx in ((0, 1), (1, 0)):
        h, w, _ = xyz.shape
        p = np.where(ok[..., None], xyz, np.nan)
        before, across, after = (np.full_like(p, np.nan) for _ in range(3))
        if dx:
            before[:, 1:] = p[:, 1:] - p[:, :-1]
            after[:, :-1] = before[:, 1:]
            across[1:-1] = p[2:] - p[:-2]
        else:
            before[1:] = p[1:] - p[:-1]
            after[:-1] = before[1:]
            across[:, 1:-1] = p[:, 2:] - p[:, :-2]

        def normal(step):
            n = np.cross(step, across)
            n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
            return np.where((np.sum(n * p, axis=-1) > 0)[..., None], -n, n)

        na, nb = normal(before)[: h - dy, : w - dx], normal(after)[dy:, dx:]
        link = p[dy:, dx:] - p[: h - dy, : w - dx]
        length = np.linalg.norm(link, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            side = np.fmax(np.linalg.norm(before[: h - dy, : w - dx], axis=-1), np.linalg.norm(after[dy:, dx:], axis=-1))
            expected = (np.nan_to_num(np.sum((na - nb) * link, axis=-1) / length, nan=0.0),
                        np.nan_to_num(np.minimum(np.abs(np.sum(na * link, -1)), np.abs(np.sum(nb * link, -1))), nan=0.0),
                        np.nan_to_num(length / side, nan=0.0, posinf=0.0))
        for got, want in zip(_link_geometry(xyz, ok, dy, dx), expected):
            assert got.dtype == want.dtype and np.array_equal(got, want)


def test_label_medians_are_numpy_medians():
    from mvss_geo.geometric_segmenter import _label_medians

    rng = np.random.default_rng(1)
    labels = rng.integers(0, 7, (30, 40))
    labels[labels == 5] = 0                           # label 5 has no values: NaN
    values = np.round(rng.normal(0.01, 0.01, labels.shape), 3)   # rounded: ties and even counts
    got = _label_medians(values, labels, 6)
    for i in range(1, 7):
        v = values[labels == i]
        assert (np.isnan(got[i - 1]) and len(v) == 0) or got[i - 1] == np.median(v)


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


def test_pretrain_from_weights_on_the_clutter_domain(tmp_path, capsys):
    import torch

    from adapt.checkpoint import load_network, save_checkpoint
    from adapt.cli import main
    from adapt.networks import build_network

    torch.manual_seed(3)
    init = tmp_path / "init.pt"
    tuned = {"kappa": 10.0, "merge_dist": 0.1, "min_valid_fraction": 0.5}
    save_checkpoint(init, build_network("small"), size=(32, 24), clustering=tuned)
    common = ["pretrain", "--domain", "clutter", "--scenes", "1", "--views", "2", "--render-size", "64x48",
              "--size", "32x24", "--batch-size", "2", "--steps", "4"]
    assert main(common + ["--init", str(init), "--until", "0", "--out", str(tmp_path / "a.pt")]) == 0
    same = load_network(tmp_path / "a.pt").state_dict()
    start = load_network(init).state_dict()
    assert all(torch.equal(same[k], start[k]) for k in start)      # --until 0: the given weights, untouched
    from adapt.checkpoint import read_checkpoint

    kept = read_checkpoint(tmp_path / "a.pt")["segmenter"]["clustering"]
    assert {k: kept[k] for k in tuned} == tuned                    # and their mean-shift options
    assert main(common + ["--init", str(init), "--until", "2", "--out", str(tmp_path / "b.pt")]) == 0
    moved = load_network(tmp_path / "b.pt").state_dict()
    assert not all(torch.equal(moved[k], start[k]) for k in start)
    assert main(common + ["--init", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "c.pt")]) == 1
    assert "missing.pt" in capsys.readouterr().err


def test_pretrain_renders_the_scenes_of_several_data_seeds(tmp_path, capsys):
    from adapt.cli import main
    from adapt.train_seg import SegSamples, render_samples

    common = ["pretrain", "--domain", "clutter", "--scenes", "1", "--views", "2", "--render-size", "64x48",
              "--size", "32x24", "--batch-size", "2", "--steps", "1"]
    cache = tmp_path / "two.npz"
    assert main(common + ["--data-seed", "4", "7", "--cache", str(cache), "--out", str(tmp_path / "a.pt")]) == 0
    both = SegSamples.load(cache)
    parts = [render_samples("clutter", 1, 2, seed=s, size=(32, 24), render_size=(64, 48), progress=False)
             for s in (4, 7)]
    assert len(both) == 4 and both.names[0].startswith("seed_4/") and both.names[2].startswith("seed_7/")
    assert (both.labels[:2] == parts[0].labels).all() and (both.labels[2:] == parts[1].labels).all()
    assert not (parts[0].labels == parts[1].labels).all()               # the seeds' layouts differ
    # the cache remembers its seeds; a seed given twice would repeat its scenes
    assert main(common + ["--data-seed", "4", "--cache", str(cache), "--out", str(tmp_path / "b.pt")]) == 1
    assert main(common + ["--data-seed", "4", "4", "--out", str(tmp_path / "c.pt")]) == 1
    assert "given twice" in capsys.readouterr().err
