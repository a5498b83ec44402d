"""Quantised depth: the lattice is found where it exists (and only there), smoothed away, and the
geometric segmenter no longer cuts a surface at every step."""
from pathlib import Path

import numpy as np
import pytest

from mvss_geo.depth_quantisation import quantisation_step, smooth_quantised
from mvss_geo.frame import RGBDFrame
from mvss_geo.geometric_segmenter import GeometricSegmenter
from mvss_geo.metrics import segmentation_prf

KINECT_STEP = 0.125 / (580.0 * 0.075)      # 1/8 px of disparity at f = 580 px, baseline 7.5 cm (1/m)
KITCHEN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"


def _far_table(quantise: bool, noise_m: float = 0.0, seed: int = 0) -> RGBDFrame:
    """A table seen at 50 degrees from about 1.9 m, two boxes 6 cm high on it; depth on Kinect's
    inverse-depth lattice when `quantise`, plus Gaussian noise of noise_m."""
    h, w = 120, 160
    K = np.array([[580.0, 0, w / 2 - 0.5], [0, 580.0, h / 2 - 0.5], [0, 0, 1]])   # 3 mm pixels at 1.9 m
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    tilt = np.radians(50.0)
    normal = np.array([0.3, -np.sin(tilt), -np.cos(tilt)])           # faces the camera, turned a little:
    normal /= np.linalg.norm(normal)                                  # the steps run across rows and columns
    depth = 1.9 * -normal[2] / -(rays @ normal)
    labels = np.zeros((h, w), np.int32)
    for k, (y0, y1, x0, x1) in enumerate(((30, 70, 20, 65), (50, 100, 95, 140)), start=1):
        depth[y0:y1, x0:x1] -= 0.06
        labels[y0:y1, x0:x1] = k
    if quantise:
        depth = 1.0 / (np.round(1.0 / depth / KINECT_STEP) * KINECT_STEP)
    depth = np.round(depth + np.random.default_rng(seed).normal(0, noise_m, depth.shape), 3)   # stored in mm
    return RGBDFrame(rgb=np.zeros((h, w, 3), np.uint8), depth_m=depth.astype(np.float32), K=K, labels=labels)


def test_the_lattice_is_measured_where_it_exists_and_only_there():
    assert quantisation_step(_far_table(True).depth_m) == pytest.approx(KINECT_STEP, rel=0.02)
    assert quantisation_step(_far_table(False, noise_m=0.001).depth_m) == 0.0   # mm storage of a noisy sensor
    assert quantisation_step(_far_table(True, noise_m=0.004).depth_m) == 0.0     # noise after the rounding
    assert quantisation_step(np.zeros((20, 20), np.float32)) == 0.0


def test_smoothing_restores_the_surface_and_keeps_the_depth_edges():
    q, exact = _far_table(True), _far_table(False)
    table = (q.labels == 0)
    inner = np.zeros_like(table)
    inner[5:-5, 5:-5] = True
    smooth = smooth_quantised(q.depth_m, quantisation_step(q.depth_m))
    before = np.abs(q.depth_m - exact.depth_m)[table & inner].mean()
    after = np.abs(smooth - exact.depth_m)[table & inner].mean()
    assert after < 0.5 * before
    box_error = np.abs(smooth - exact.depth_m)[q.labels > 0]
    assert box_error.mean() < 0.003 and np.percentile(box_error, 95) < 0.01   # the 6 cm box edges stay steps
    holes = q.depth_m.copy()
    holes[10:14, 10:14] = 0
    assert (smooth_quantised(holes, KINECT_STEP)[10:14, 10:14] == 0).all()


def test_the_geometric_segmenter_no_longer_cuts_at_every_step():
    f = _far_table(True)
    raw = GeometricSegmenter(stride=1, min_points=20, dequantise_radius=0).segment(f)
    lab = GeometricSegmenter(stride=1, min_points=20).segment(f)
    fixed, cut = segmentation_prf(f.labels, lab), segmentation_prf(f.labels, raw)
    assert fixed.n_pred == 2 and fixed.overlap_f > 0.95
    assert cut.n_pred > 2 and fixed.boundary_f > cut.boundary_f + 0.2      # fragments at the steps without it


@pytest.mark.skipif(not KITCHEN.is_dir(), reason="needs ../shared/data/7scenes-redkitchen")
def test_kinect_depth_of_the_kitchen_is_found_on_its_lattice():
    from mvss_geo.datasets import open_sequence

    frame = open_sequence(KITCHEN)[0]
    assert quantisation_step(frame.depth_m) == pytest.approx(KINECT_STEP, rel=0.03)


def test_the_adaptations_geometric_pseudo_labels_get_the_smoothing_too():
    from adapt.mvss.pseudo import geometric_pseudo_labels

    f = _far_table(True)
    labels = geometric_pseudo_labels(f.depth_m, f.K)
    raw = geometric_pseudo_labels(f.depth_m, f.K, dequantise_radius=0)
    assert labels.max() == 2 and segmentation_prf(f.labels, np.maximum(labels, 0)).overlap_f > 0.95
    assert raw.max() > 2
