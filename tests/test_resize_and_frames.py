"""mvss_geo.resize (the one resize-with-K) and the one frame-range syntax START:STOP[:STEP]."""
import numpy as np
import pytest

from mvss_geo.command_line import parse_frame_range
from mvss_geo.errors import ConfigError
from mvss_geo.geometry import scale_intrinsics
from mvss_geo.resize import resize_depth_valid_mean, resize_nearest, resize_rgbd


def test_resize_rgbd_scales_K_and_samples_pixel_centres():
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = np.arange(48 * 64, dtype=np.float32).reshape(48, 64)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    r, d, K2 = resize_rgbd(rgb, depth, K, (32, 24))
    assert r.shape == (24, 32, 3) and d.shape == (24, 32)
    np.testing.assert_allclose(K2, scale_intrinsics(K, 0.5, 0.5))
    assert d[0, 0] == depth[1, 1] and d[-1, -1] == depth[-1, -1]  # floor((x + 0.5) * 2)
    same = resize_rgbd(rgb, depth, K, (64, 48))
    assert same[0] is rgb and same[1] is depth and same[2] is K


def test_valid_mean_depth_ignores_holes():
    depth = np.array([[1.0, 0.0], [3.0, 0.0]], np.float32)
    assert resize_depth_valid_mean(depth, (1, 1))[0, 0] == pytest.approx(2.0)  # half valid: kept
    assert resize_depth_valid_mean(np.array([[1.0, 0, 0, 0]], np.float32), (1, 1))[0, 0] == 0.0
    _, d, _ = resize_rgbd(np.zeros((2, 2, 3), np.uint8), depth, np.eye(3), (1, 1), depth="valid_mean")
    assert d[0, 0] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        resize_rgbd(np.zeros((2, 2, 3), np.uint8), depth, np.eye(3), (1, 1), depth="bilinear")


def test_resize_nearest_keeps_labels_integer():
    lab = np.array([[1, 2], [3, 4]], np.int32)
    out = resize_nearest(lab, (4, 4))
    assert out.dtype == np.int32 and set(np.unique(out)) == {1, 2, 3, 4}


@pytest.mark.parametrize("text, expected", [("0:100", slice(0, 100)), ("5", slice(5, None)), ("::2", slice(None, None, 2)),
                                            ("10:", slice(10, None)), ("1:9:3", slice(1, 9, 3))])
def test_frame_range(text, expected):
    assert parse_frame_range(text) == expected


@pytest.mark.parametrize("text", ["a:b", "1:2:3:4", "0:10:0", "1.5:3"])
def test_bad_frame_range_names_the_flag(text):
    with pytest.raises(ConfigError, match="--frames"):
        parse_frame_range(text)


def test_odometry_frames_flag_sets_the_range():
    import argparse

    from odometry.cli.run import add_range_arguments, frames_to_range

    p = argparse.ArgumentParser()
    add_range_arguments(p)
    args = p.parse_args(["seq", "--frames", "150:300:2"])
    frames_to_range(args)
    assert (args.start, args.end, args.stride) == (150, 300, 2)
    with pytest.raises(ConfigError):
        frames_to_range(p.parse_args(["seq", "--frames", "1:5", "--start", "2"]))
