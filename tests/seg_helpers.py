"""Tiny hand-made RGB-D tabletop frames for the segmentation tests (no renderer needed)."""
import numpy as np

from mvss_geo.frame import RGBDFrame
from mvss_geo.geometry import relative_pose, reproject, warp_labels


def box_scene(width=64, height=48, boxes=((10, 20, 12, 24), (30, 44, 20, 34)), name="f0",
              table_z=0.8, box_h=0.06, seed=0) -> RGBDFrame:
    """A fronto-parallel table at `table_z` m with boxes (x0, x1, y0, y1 in pixels) `box_h` m closer to the camera."""
    rng = np.random.default_rng(seed)
    K = np.array([[60.0, 0, width / 2 - 0.5], [0, 60.0, height / 2 - 0.5], [0, 0, 1]])
    depth = np.full((height, width), table_z, np.float32)
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[:] = (120, 110, 90)
    labels = np.zeros((height, width), np.int32)
    for k, (x0, x1, y0, y1) in enumerate(boxes, start=1):
        depth[y0:y1, x0:x1] = table_z - box_h
        rgb[y0:y1, x0:x1] = rng.integers(0, 255, 3)
        labels[y0:y1, x0:x1] = k
    return RGBDFrame(rgb=rgb, depth_m=depth, K=K, labels=labels, name=name)


def warped_label_agreement(frames, abs_tol: float, rel_tol: float,
                           pairs=((0, 1), (0, 4), (2, 7), (7, 3))) -> np.ndarray:
    """Per view pair (i, j): the share of co-visible pixels where view i's labels, warped into view j with the
    ground-truth poses and depths, equal view j's labels."""
    out = []
    for i, j in pairs:
        a, b = frames[i], frames[j]
        rep = reproject(a.depth_m, a.K, relative_pose(a.T_world_cam, b.T_world_cam), b.K, b.depth_m.shape,
                        depth_t=b.depth_m, abs_tol_m=abs_tol, rel_tol=rel_tol)
        warped = warp_labels(a.labels, rep, b.depth_m.shape)
        m = (warped >= 0) & (b.depth_m > 0)
        assert m.sum() > 200, f"views {i}->{j} share only {m.sum()} pixels"
        out.append(float((warped[m] == b.labels[m]).mean()))
    return np.array(out)
