"""PyTorch side of mvss-geo: segmentation embedding networks, losses, clustering,
the SfMLearner pose network, the MVSS adaptation trainer and the `mvss` command (`adapt.cli`).

    from adapt import AdaptConfig, adapt, load_segmenter
    seg = load_segmenter()                               # the shipped pretrained network
    result = adapt([sequence], seg, AdaptConfig(pose="posegraph"), out_dir="runs/adapted")

Names are imported on first use, so `import adapt` loads no torch.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "load_segmenter": "adapt.checkpoint", "save_checkpoint": "adapt.checkpoint",
    "AdaptConfig": "adapt.mvss.config", "adapt": "adapt.mvss.trainer",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'adapt' has no attribute {name!r}")
