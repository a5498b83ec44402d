"""Geometric pose sources (RGB-D odometry, ICP, KISS-ICP, TSDF frame-to-model, GTSAM pose graph).

Standalone: depends on mvss_geo's torch-free core only. Learned backends plug
in by name through the `odometry.backends` entry-point group (see registry).
"""
from odometry.base import PoseSource, RelativePose, Trajectory, check_forward_backward

__all__ = ["PoseSource", "RelativePose", "Trajectory", "check_forward_backward"]
