"""Segmentation checkpoints: network config + weights + segmenter options (+ training state for resume).

A checkpoint is a torch file holding a plain dict:
    format          "mvss-seg/1"
    network         registry name ("small", "ucn") and network_options (its build kwargs)
    state_dict      the weights
    segmenter       {"size": [W, H], "clustering": {...}} used at inference
    training        None, or {"step", "optimizer", "rng", "config", ...} for `--resume`
    meta            free-form provenance (command, data, time)
Saves are atomic (temporary file + os.replace), so an interrupted save never
leaves a truncated checkpoint.
"""
from __future__ import annotations

import io
import logging
from pathlib import Path
from typing import Any, Optional, Union

import torch

from adapt.networks import EmbeddingNet, build_network
from adapt.segmenter import DEFAULT_SIZE, ClusterOptions, Segmenter
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.io_utils import atomic_write_bytes

log = logging.getLogger(__name__)

FORMAT = "mvss-seg/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "seg_small_pretrain.pt"
SUPERVISED_WEIGHTS = WEIGHTS_DIR / "seg_small_supervised.pt"
#: the supervised upper bound of the `clutter` synthetic domain (docs/synth.md, "Clutter domain")
SUPERVISED_CLUTTER_WEIGHTS = WEIGHTS_DIR / "seg_small_supervised_clutter.pt"


def save_checkpoint(
    path: Union[str, Path],
    network: EmbeddingNet,
    size: tuple[int, int] = DEFAULT_SIZE,
    clustering: ClusterOptions | dict | None = None,
    training: Optional[dict] = None,
    meta: Optional[dict] = None,
) -> Path:
    """Write `network` (and optionally its training state) to `path` atomically; returns the path.

    Refuses to write weights containing NaN/inf (a poisoned checkpoint would break every later run).
    """
    state = {k: v.detach().cpu().clone() for k, v in network.state_dict().items()}
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise ConfigError(f"{path}: refusing to save a checkpoint with non-finite weights in {bad[:3]}")
    if isinstance(clustering, ClusterOptions):
        clustering = clustering.to_dict()
    ckpt = {
        "format": FORMAT,
        "network": network.config_name,
        "network_options": dict(network.config_options),
        "state_dict": state,
        "segmenter": {"size": [int(size[0]), int(size[1])], "clustering": ClusterOptions.from_dict(clustering).to_dict()},
        "training": training,
        "meta": dict(meta or {}),
    }
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    return atomic_write_bytes(path, buf.getvalue())


def read_checkpoint(path: Union[str, Path]) -> dict[str, Any]:
    """The raw checkpoint dict, on the CPU. Raises DataError if the file is missing or not a checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, not a torch file, ...
        raise DataError(f"{path}: cannot read checkpoint: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise DataError(f"{path}: not an mvss segmentation checkpoint (format {ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt).__name__})")
    return ckpt


def load_network(path: Union[str, Path], network: Optional[EmbeddingNet] = None) -> EmbeddingNet:
    """Load the weights of `path` into `network` (built from the checkpoint's own config when None).

    Raises:
        ConfigError: `network` is of another configuration (name or options) than the
            checkpoint, or the weights do not fit it; the message names both.
    """
    ckpt = read_checkpoint(path)
    if network is None:
        network = build_network(ckpt["network"], **ckpt.get("network_options", {}))
    elif network.config_name != ckpt["network"] or dict(network.config_options) != dict(ckpt.get("network_options", {})):
        raise ConfigError(
            f"{path}: checkpoint is for network {ckpt['network']!r} {ckpt.get('network_options')}, "
            f"but the network given is {network.config_name!r} {network.config_options}"
        )
    try:
        network.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise ConfigError(
            f"{path}: weights of network {ckpt['network']!r} do not fit network {network.config_name!r}: {exc}"
        ) from exc
    return network


def load_segmenter(path: Union[str, Path, None] = None, **cluster_overrides) -> Segmenter:
    """A Segmenter from a checkpoint (default: the shipped adapt/weights/seg_small_pretrain.pt), in eval mode.

    `cluster_overrides` replace clustering options stored in the checkpoint (e.g. kappa=15).
    """
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    ckpt = read_checkpoint(path)
    network = load_network(path)
    network.eval()
    seg = ckpt.get("segmenter", {})
    clustering = dict(seg.get("clustering") or {})
    clustering.update(cluster_overrides)
    return Segmenter(network, tuple(seg.get("size", DEFAULT_SIZE)), clustering)


def set_checkpoint_clustering(path: Union[str, Path], clustering: ClusterOptions | dict, note: Optional[dict] = None) -> Path:
    """Replace the inference clustering options stored in a checkpoint (weights and training state kept)."""
    ckpt = read_checkpoint(path)
    if isinstance(clustering, ClusterOptions):
        clustering = clustering.to_dict()
    ckpt["segmenter"]["clustering"] = ClusterOptions.from_dict(clustering).to_dict()
    if note:
        ckpt.setdefault("meta", {}).update(note)
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    return atomic_write_bytes(path, buf.getvalue())
