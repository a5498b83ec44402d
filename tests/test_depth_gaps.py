"""One-pixel gaps of splatted registered depth: filled between agreeing samples, kept at edges and in
wider holes; the readers fill them when the first frame is such a lattice."""
import cv2
import numpy as np
import pytest

from mvss_geo import open_sequence
from mvss_geo.datasets import SubsetSequence
from mvss_geo.depth_gaps import LATTICE_SHARE, fill_gaps, gap_share
from mvss_geo.errors import ConfigError


def _slanted_plane(h: int = 40, w: int = 48) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return 0.8 + 0.002 * u + 0.001 * v


def _lattice(depth: np.ndarray) -> np.ndarray:
    """Zero rows and columns one pixel wide, every 4th and 5th (as splatting leaves them)."""
    out = depth.copy()
    out[1::4] = 0
    out[:, 3::5] = 0
    return out


def test_a_lattice_of_one_pixel_gaps_is_filled_with_the_surface():
    plane = _slanted_plane()
    holed = _lattice(plane)
    assert gap_share(holed) > 0.3
    filled = fill_gaps(holed)
    inner = (slice(1, -1), slice(1, -1))
    assert (filled[inner] > 0).all()
    np.testing.assert_allclose(filled[inner], plane[inner], atol=1e-5)
    assert gap_share(filled) == 0.0
    assert (holed[1::4] == 0).all(), "the input is not changed"


def test_gaps_at_depth_edges_and_wider_holes_stay_holes():
    d = np.full((20, 20), 1.0, np.float32)
    d[:, 10:] = 1.5                    # a step of 50 cm
    d[:, 9] = 0                        # a one-pixel gap at the step: neighbours disagree
    d[5:8, 2:5] = 0                    # a 3 x 3 hole
    filled = fill_gaps(d)
    assert (filled[:, 9] == 0).all()
    assert (filled[6, 3] == 0)
    assert gap_share(d) < 0.05


def test_readers_fill_a_lattice_sequence_automatically_and_leave_ordinary_depth(make_7scenes, tmp_path):
    root = make_7scenes(numbers=(0, 1), h=40, w=48)
    plain = open_sequence(root)
    assert not plain.fills_depth_gaps
    before = plain[0].depth_m
    for n in (0, 1):                   # the same frames with splatting gaps
        path = root / f"frame-{n:06d}.depth.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert cv2.imwrite(str(path), _lattice(raw.astype(np.float32)).astype(np.uint16))
    holed = open_sequence(root)
    assert gap_share(cv2.imread(str(root / "frame-000000.depth.png"), -1).astype(np.float32)) > LATTICE_SHARE
    assert holed.fills_depth_gaps
    frame = holed[1]
    assert (frame.depth_m[1:-1, 1:-1] > 0).mean() > 0.95
    assert open_sequence(root, fill_depth_gaps=True).fills_depth_gaps
    assert SubsetSequence(holed, [1]).fills_depth_gaps
    kept = open_sequence(root, fill_depth_gaps=False)
    assert not kept.fills_depth_gaps and (kept[0].depth_m > 0).mean() < 0.7
    # filled values are the surface's own (the fixture's box edges stay where they were)
    inner = (before > 0) & (holed[0].depth_m > 0)
    assert np.abs(holed[0].depth_m[inner] - before[inner]).max() < 0.01
    with pytest.raises(ConfigError, match="fill_depth_gaps"):
        open_sequence(root, fill_depth_gaps="yes")


def test_the_depth_as_stored_flag_and_the_trajectory_cache_tell_filled_depth_apart(make_7scenes, tmp_path):
    from adapt.mvss.poses import TrackedPairPoses
    from mvss_geo.command_line import reader_options

    assert reader_options(None, depth_as_stored=True) == {"fill_depth_gaps": False}
    assert reader_options(None) == {}
    root = make_7scenes(numbers=(0, 1, 2), h=40, w=48)
    for n in (0, 1, 2):
        path = root / f"frame-{n:06d}.depth.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert cv2.imwrite(str(path), _lattice(raw.astype(np.float32)).astype(np.uint16))
    cache = tmp_path / "cache"
    cache.mkdir()
    for option in ("auto", False):
        TrackedPairPoses("rgbd").prepare(0, open_sequence(root, fill_depth_gaps=option), cache_dir=cache)
    assert len(list(cache.glob("trajectory_*.npz"))) == 2, "a trajectory of filled depth is not reused for stored depth"
