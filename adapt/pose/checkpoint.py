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
        "net": {"n_refs": net.n_refs, "output_exp": net.output_exp, "rotation": net.rotation,
                "pivot": getattr(net, "pivot", "none"), "symmetric": getattr(net, "symmetric", False)},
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


def load_pose_network(path) -> tuple[PoseExpNet, dict]:
    """PoseExpNet with the weights of `path` (eval mode), and the checkpoint's config."""
    state = load_checkpoint(path)
    net = PoseExpNet(**state["net"])
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    net.eval()
    return net, state.get("config", {})


def export_pose_weights(src, dst, note: str = "", track: Optional[dict] = None) -> Path:
    """A small inference-only copy of checkpoint `src`: weights as float16, no optimiser state, the
    explainability decoder dropped (poses do not use it), config kept plus `note` (e.g. the command
    that made it) and `track` (default options of the `sfm` pose source, e.g. {"keyframe_stride": 1}).
    `load_pose_network` reads it back as float32."""
    state = load_checkpoint(src)
    net = PoseExpNet(**{**state["net"], "output_exp": False})
    keep = {k: v for k, v in state["model"].items() if k in net.state_dict()}
    net.load_state_dict(keep)
    config = dict(state.get("config", {}))
    if note:
        config["note"] = note
    if track:
        config["track"] = dict(track)
    out = {
        "format": FORMAT,
        "net": {"n_refs": net.n_refs, "output_exp": False, "rotation": net.rotation,
                "pivot": net.pivot, "symmetric": net.symmetric},
        "model": {k: v.half() if v.is_floating_point() else v for k, v in net.state_dict().items()},
        "optimizer": None,
        "step": int(state.get("step", 0)),
        "config": config,
        "history": list(state.get("history", []))[-5:],
    }
    buf = io.BytesIO()
    torch.save(out, buf)
    return atomic_write_bytes(dst, buf.getvalue())
