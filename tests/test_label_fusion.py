"""Video-wide label fusion (mvss_geo.label_fusion) on tiny synthetic scenes with exact poses and labels."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.geometry import scale_intrinsics
from mvss_geo.label_fusion import (FusionConfig, LabelFusion, fuse_labels, render_labels,
                                   resample_depth, voxel_centres, voxel_keys)
from mvss_geo.metrics.segmentation import segmentation_prf


def corrupt_labels(labels: np.ndarray, rng: np.random.Generator, p_split: float = 0.3, p_merge: float = 0.3,
                   p_drop: float = 0.15, blobs: int = 3) -> np.ndarray:
    """A noisy per-frame segmentation of the true labels: ids permuted, segments split along a random
    line, pairs merged, segments missed (background), and a few rectangles of a wrong label."""
    out = labels.copy()
    h, w = labels.shape
    ids = [int(i) for i in np.unique(labels) if i >= 1]
    nxt = max(ids, default=0) + 1
    vv, uu = np.mgrid[0:h, 0:w]
    for i in ids:
        m = labels == i
        r = rng.random()
        if r < p_drop:
            out[m] = 0
        elif r < p_drop + p_split and m.sum() > 20:
            cy, cx = vv[m].mean(), uu[m].mean()
            a = rng.uniform(0, np.pi)
            side = (np.cos(a) * (uu - cx) + np.sin(a) * (vv - cy)) > 0
            out[m & side] = nxt
            nxt += 1
    if len(ids) >= 2 and rng.random() < p_merge:
        a, b = rng.choice(ids, 2, replace=False)
        out[out == b] = a
    for _ in range(blobs):
        bh, bw = rng.integers(3, max(4, h // 6)), rng.integers(3, max(4, w // 6))
        y, x = rng.integers(0, h - bh), rng.integers(0, w - bw)
        out[y:y + bh, x:x + bw] = rng.choice([0] + ids) if ids else 0
    # ids permuted per frame
    present = np.unique(out[out >= 1])
    perm = np.zeros(int(out.max()) + 1, dtype=np.int32)
    perm[present] = rng.permutation(len(present)) + 1
    return np.where(out >= 1, perm[np.maximum(out, 0)], out).astype(np.int32)


@pytest.fixture(scope="module")
def scene():
    from mvss_geo.synth import SynthConfig, render_scene

    frames = render_scene(SynthConfig.for_domain("target"), seed=7, frames=16, size=(160, 120))
    return frames, np.stack([f.T_world_cam for f in frames])


def _masked_f(gt, pred):
    """Overlap F on the pixels the fused labels label (ignored pixels left out)."""
    return segmentation_prf([np.where(p < 0, -1, g) for g, p in zip(gt, pred)], pred).overlap_f


def test_gt_labels_with_gt_poses_reproduce_the_truth(scene):
    frames, T = scene
    gt = [f.labels for f in frames]
    fused = fuse_labels(frames, T, gt)
    out = render_labels(fused, frames, T)
    assert fused.n_instances == len(np.unique(np.concatenate([g.ravel() for g in gt]))) - 1
    lab = np.concatenate([o.ravel() for o in out])
    g = np.concatenate([x.ravel() for x in gt])
    labelled = lab >= 0
    assert labelled.mean() > 0.85                       # all but missing depth and a few boundary voxels
    # each fused id stands for one true id on >= 95 % of its pixels, in every frame (consistent ids)
    for k in range(0, fused.n_instances + 1):
        on = labelled & (lab == k)
        top = np.bincount(g[on]).max() if on.any() else 0
        assert top >= 0.95 * on.sum()
    assert _masked_f(gt, out) > 0.97
    assert segmentation_prf(gt, out).overlap_f > 0.9   # ignored pixels counted as misses


def test_noisy_labels_are_denoised(scene):
    frames, T = scene
    gt = [f.labels for f in frames]
    rng = np.random.default_rng(0)
    noisy = [corrupt_labels(g, rng) for g in gt]
    fused = fuse_labels(frames, T, noisy)
    out = render_labels(fused, frames, T)
    f_noisy = segmentation_prf(gt, noisy).overlap_f
    f_fused = segmentation_prf(gt, out).overlap_f
    assert f_fused > f_noisy + 0.05, (f_noisy, f_fused)
    assert _masked_f(gt, out) > _masked_f(gt, [np.where(o < 0, -1, n) for o, n in zip(out, noisy)]) + 0.05


def test_ids_are_consistent_across_frames(scene):
    frames, T = scene
    gt = [f.labels for f in frames]
    rng = np.random.default_rng(1)
    permuted = []
    for g in gt:  # the same segmentation, ids shuffled in every frame
        ids = np.unique(g[g >= 1])
        lut = np.zeros(int(g.max()) + 1, dtype=np.int32)
        lut[ids] = rng.permutation(len(ids)) + 1
        permuted.append(np.where(g >= 1, lut[g], g))
    out = render_labels(fuse_labels(frames, T, permuted), frames, T)
    for k in np.unique(np.concatenate([g.ravel() for g in gt])):
        if k == 0:
            continue
        fused_ids = np.concatenate([o[(g == k) & (o >= 1)] for o, g in zip(out, gt)])
        assert np.bincount(fused_ids).max() >= 0.97 * len(fused_ids)  # one fused id per true object


def test_min_views_drops_an_instance_seen_once(scene):
    frames, T = scene
    labels = [f.labels.copy() for f in frames]
    patch = (slice(40, 60), slice(60, 90))
    labels[5][patch] = 99                                # a segment that appears in one frame only
    for min_views in (1, 3):
        fused = fuse_labels(frames, T, labels, config=FusionConfig(min_views=min_views))
        out = fused.render(frames[5].depth_m, frames[5].K, T[5])
        stray = fused.frames[5].instance_ids[list(fused.frames[5].segment_ids).index(99)]
        if min_views == 1:
            assert stray not in fused.dropped and fused.instance_views.min() >= 0
        else:
            assert stray in fused.dropped and stray not in fused.raw_to_final
            assert not np.any(out[patch] == fused.raw_to_final.get(int(stray), -99))


def test_invalid_frames_are_not_fused_and_render_ignore(scene):
    frames, T = scene
    gt = [f.labels for f in frames]
    valid = np.ones(len(frames), bool)
    valid[3] = False
    fused = fuse_labels(frames, T, gt, valid=valid)
    assert not fused.frames[3].fused and "invalid" in fused.frames[3].reason
    out = render_labels(fused, frames, T, valid=valid)
    assert np.all(out[3] == -1) and np.any(out[4] >= 1)


def test_empty_maps_are_flagged_not_crashing(scene):
    frames, T = scene
    gt = [f.labels for f in frames]
    none_valid = fuse_labels(frames, T, gt, valid=np.zeros(len(frames), bool))
    assert none_valid.empty and "no frame" in none_valid.reason
    assert np.all(none_valid.render(frames[0].depth_m, frames[0].K, T[0]) == -1)
    background = fuse_labels(frames, T, [np.zeros_like(g) for g in gt])
    assert background.empty and "background" in background.reason
    out = background.render(frames[0].depth_m, frames[0].K, T[0])
    assert set(np.unique(out)) <= {-1, 0} and np.any(out == 0)
    assert background.summary()["instances"] == 0


def test_labels_at_another_resolution_and_render_at_network_size(scene):
    frames, T = scene
    small = [f.labels[::2, ::2] for f in frames]          # 80 x 60 labels of 160 x 120 frames
    fused = fuse_labels(frames, T, small)
    n_true = len(np.unique(np.concatenate([f.labels.ravel() for f in frames]))) - 1
    assert fused.n_instances == n_true
    f = frames[2]
    K_net = scale_intrinsics(f.K, 0.5, 0.5)
    out = fused.render(f.depth_m, f.K, T[2], K_net, (80, 60))
    assert out.shape == (60, 80) and np.mean(out >= 0) > 0.85
    assert _masked_f([small[2]], [out]) > 0.95
    assert np.array_equal(fused.render(f.depth_m, f.K, T[2], size=(80, 60)), out)  # K scaled by default
    # the network-size render agrees with the full-size render at the same rays, where both label
    full = fused.render(f.depth_m, f.K, T[2])
    v = np.floor((np.arange(60) + 0.5) * 2).astype(int)
    u = np.floor((np.arange(80) + 0.5) * 2).astype(int)
    both = (out >= 0) & (full[v[:, None], u[None, :]] >= 0)
    assert both.mean() > 0.7
    assert np.mean(out[both] == full[v[:, None], u[None, :]][both]) > 0.97


def test_resample_depth_identity_and_scaling():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 1.5, (12, 16)).astype(np.float32)
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])
    assert np.array_equal(resample_depth(d, K, K, d.shape), d)
    up = resample_depth(d, K, scale_intrinsics(K, 2, 2), (24, 32))
    assert np.array_equal(up, np.repeat(np.repeat(d, 2, 0), 2, 1))


def test_voxel_keys_round_trip_and_range():
    pts = np.array([[0.004, -0.013, 1.2], [-3.0, 2.5, 0.0]])
    c = voxel_centres(voxel_keys(pts, 0.01), 0.01)
    assert np.all(np.abs(c - pts) <= 0.005 + 1e-9)
    with pytest.raises(DataError, match="metres"):
        voxel_keys(np.array([[400.0, 0, 0]]), 0.01)


def test_bad_input_is_named():
    with pytest.raises(ConfigError, match="voxel_m"):
        FusionConfig(voxel_m=0)
    with pytest.raises(ConfigError, match="unknown"):
        FusionConfig.from_dict({"voxel": 0.01})
    fusion = LabelFusion()
    d = np.ones((4, 5), np.float32)
    K = np.array([[5.0, 0, 2], [0, 5.0, 1.5], [0, 0, 1]])
    with pytest.raises(DataError, match="f3: labels below -1"):
        fusion.add(d, K, np.eye(4), np.full((4, 5), -2), name="f3")
    with pytest.raises(DataError, match="integer"):
        fusion.add(d, K, np.eye(4), np.zeros((4, 5), np.float32))
    with pytest.raises(DataError, match="3 frames but poses"):
        fuse_labels([None] * 3, np.tile(np.eye(4), (2, 1, 1)), [None] * 3)
    assert not fusion.add(d, K, np.full((4, 4), np.nan), np.ones((4, 5), np.int32)).fused


def test_ply_opens_as_a_point_cloud(scene, tmp_path):
    import open3d as o3d

    from mvss_geo.label_fusion import write_instances_ply

    frames, T = scene
    fused = fuse_labels(frames, T, [f.labels for f in frames])
    path = write_instances_ply(tmp_path / "inst.ply", fused)
    pcd = o3d.io.read_point_cloud(str(path))
    assert len(pcd.points) == int(np.count_nonzero(fused.voxel_labels >= 1)) and pcd.has_colors()


def test_cli_writes_its_outputs(tmp_path):
    import cv2

    from adapt.cli import main
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    root = tmp_path / "synth"
    write_dataset(root, SynthConfig.for_domain("target"), scenes=1, frames=6, seed=0, split="adapt", size=(96, 72))
    seq = root / "scenes" / "scene_0000" / "kinect"
    out = tmp_path / "fused"
    assert main(["fuse", str(seq), "--pose", "gt", "--labels", "gt", "--out", str(out), "--min-views", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["instances"] >= 1 and len(summary["frames"]) == 6
    names = sorted(p.name for p in (out / "labels").iterdir())
    assert len(names) == 6 and len(list((out / "overlay").iterdir())) == 6
    lab = cv2.imread(str(out / "labels" / names[0]), cv2.IMREAD_UNCHANGED)
    assert lab.dtype == np.uint16 and lab.shape == (72, 96)
    assert (out / "instances.ply").stat().st_size > 100
    # the fused labels read back as a label folder (65535 = ignore)
    out2 = tmp_path / "fused2"
    assert main(["fuse", str(seq), "--pose", "gt", "--labels", str(out / "labels"), "--out", str(out2),
                 "--min-views", "2"]) == 0
    assert json.loads((out2 / "summary.json").read_text())["instances"] >= 1
    bad = tmp_path / "bad"
    bad.mkdir()
    assert main(["fuse", str(seq), "--pose", "gt", "--labels", str(bad), "--out", str(tmp_path / "o3")]) == 1


def test_cli_reads_a_folder_without_intrinsics_given_them_on_the_command_line(tmp_path, capsys):
    import shutil

    from adapt.cli import main
    from mvss_geo.datasets.graspnet_writer import write_dataset
    from mvss_geo.synth import SynthConfig

    root = tmp_path / "synth"
    write_dataset(root, SynthConfig.for_domain("target"), scenes=1, frames=4, seed=0, split="adapt", size=(96, 72))
    cam = root / "scenes" / "scene_0000" / "kinect"
    folder = tmp_path / "frames"                    # a plain folder: colour and depth, no intrinsics file
    folder.mkdir()
    for i in range(4):
        shutil.copy(cam / "rgb" / f"{i:04d}.png", folder / f"{i:06d}-color.png")
        shutil.copy(cam / "depth" / f"{i:04d}.png", folder / f"{i:06d}-depth.png")
    K = np.load(cam / "camK.npy")
    flag = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    out = tmp_path / "fused"
    assert main(["fuse", str(folder), "--pose", "rgbd", "--out", str(out)]) != 0
    assert "--intrinsics" in capsys.readouterr().err
    assert main(["fuse", str(folder), "--pose", "rgbd", "--intrinsics", flag, "--frames", "1:4", "--out", str(out)]) == 0
    assert len(json.loads((out / "summary.json").read_text())["frames"]) == 3
    assert main(["fuse", str(folder), "--pose", "rgbd", "--intrinsics", flag, "--frames", "x:4", "--out", str(out)]) != 0
    assert "--frames 'x:4'" in capsys.readouterr().err
    assert main(["eval-seg", str(cam), "--method", "geometric", "--intrinsics", flag]) == 0
