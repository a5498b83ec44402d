"""Geometric pose sources (RGB-D odometry, ICP, KISS-ICP, TSDF frame-to-model, GTSAM pose graph).

Standalone: depends on mvss_geo's torch-free core only. Learned backends plug
in by name through the `odometry.backends` entry-point group (see registry).

    from odometry import create, available
    traj = create("posegraph").track(sequence)     # a Trajectory

Names are imported on first use, so `import odometry` (and `odometry --help`) stays fast.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "create": "registry", "available": "registry", "register": "registry", "backend_options": "registry",
    "PoseSource": "base", "RelativePose": "base", "Trajectory": "base", "check_forward_backward": "base",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"odometry.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'odometry' has no attribute {name!r}")
