"""Pose-network checkpoints: weights, optimiser, step and the configuration, written atomically."""
from __future__ import annotations

import io
from pathlib import Path
from typing import Optional

import torch

from mvss_geo.errors import ConfigError, DataError
from mvss_geo.io_utils import atomic_write_bytes
from adapt.pose.network import PoseExpNet

FORMAT = "mvss-sfm-pose-v1"


def save_checkpoint(path, net: PoseExpNet, optimizer: Optional[torch.optim.Optimizer] = None,
                    step: int = 0, config: Optional[dict] = None, history: Optional[list] = None) -> Path:
    """Write {weights, optimiser state, step, config} to `path` atomically (tmp + os.replace)."""
    state = {
        "format": FORMAT,
        "net": {"n_refs": net.n_refs, "output_exp": net.output_exp, "rotation": net.rotation},
        "model": net.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "step": int(step),
        "config": config or {},
        "history": history or [],
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path) -> dict:
    """Read a checkpoint written by `save_checkpoint`; raises DataError/ConfigError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: pose checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise DataError(f"{path}: cannot read pose checkpoint ({exc})") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ConfigError(f"{path}: not an mvss sfm pose checkpoint (format {state.get('format') if isinstance(state, dict) else type(state).__name__!r})")
    return state


def load_network(path) -> tuple[PoseExpNet, dict]:
    """PoseExpNet with the weights of `path` (eval mode), and the checkpoint's config."""
    state = load_checkpoint(path)
    net = PoseExpNet(**state["net"])
    net.load_state_dict(state["model"])
    net.eval()
    return net, state.get("config", {})
