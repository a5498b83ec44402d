"""Embedding network + mean-shift clustering = class-agnostic instance segmenter of RGB-D frames."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Sequence, Union

import numpy as np
import torch

from adapt.clustering import mean_shift_cluster
from adapt.networks import EmbeddingNet
from adapt.preprocess import frames_to_batch, resize_nearest
from mvss_geo.errors import ConfigError
from mvss_geo.frame import RGBDFrame

#: network input size (W, H) of the small network: a quarter of 640x480 per side
DEFAULT_SIZE = (160, 120)


@dataclass
class ClusterOptions:
    """Mean-shift options (see `adapt.clustering.mean_shift_cluster`)."""

    kappa: float = 20.0
    num_seeds: int = 100
    iters: int = 10
    merge_dist: float = 0.04
    min_valid_fraction: float = 0.8
    min_pixels: Union[int, None] = None
    max_shift_pixels: int = 2000
    seed: int = 0

    @classmethod
    def from_dict(cls, d: dict | None) -> "ClusterOptions":
        d = dict(d or {})
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigError(f"unknown clustering option(s) {sorted(unknown)}; known: {[f.name for f in fields(cls)]}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


class Segmenter:
    """Segment RGB-D frames with an embedding network at `size` = (W, H) and mean shift.

    `embed` runs the network without gradients (in eval mode, restoring the
    previous mode); `segment` returns labels at the frame's own resolution.
    """

    def __init__(self, network: EmbeddingNet, size: tuple[int, int] = DEFAULT_SIZE,
                 clustering: ClusterOptions | dict | None = None, **cluster_kwargs) -> None:
        self.network = network
        self.size = (int(size[0]), int(size[1]))
        if isinstance(clustering, ClusterOptions):
            opts = clustering.to_dict()
        else:
            opts = dict(clustering or {})
        opts.update(cluster_kwargs)
        self.clustering = ClusterOptions.from_dict(opts)

    def __repr__(self) -> str:
        return f"Segmenter({self.network.config_name!r}, size={self.size}, clustering={self.clustering})"

    def embed(self, frames: Union[RGBDFrame, Sequence[RGBDFrame]]) -> torch.Tensor:
        """Frames -> Bx64xhxw embeddings at the network size (h, w) = size[::-1]."""
        if isinstance(frames, RGBDFrame):
            frames = [frames]
        batch = frames_to_batch(frames, self.size)
        return self.embed_tensors(batch["rgb"], batch["xyz"])

    def embed_tensors(self, rgb: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """Embeddings of a batch, on the network's device (the inputs are moved there)."""
        device = next(self.network.parameters()).device
        was_training = self.network.training
        self.network.eval()
        try:
            with torch.no_grad():
                return self.network(rgb.to(device), xyz.to(device))
        finally:
            self.network.train(was_training)

    def cluster(self, emb: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """CxHxW embeddings (+ HxW valid mask) -> HxW long labels at the same size."""
        return mean_shift_cluster(emb, valid, **self.clustering.to_dict())   # on the CPU

    def to(self, device: str) -> "Segmenter":
        """Move the network to `device` ("cpu", "cuda", "cuda:N"); clustering stays on the CPU."""
        self.network.to(torch_device(device))
        return self

    def segment_batch(self, frames: Sequence[RGBDFrame]) -> list[np.ndarray]:
        """Label images (HxW int32, 0 background, 1..N) of several frames, each at its own full resolution."""
        batch = frames_to_batch(frames, self.size)
        emb = self.embed_tensors(batch["rgb"], batch["xyz"])
        out = []
        for b, frame in enumerate(frames):
            lab = self.cluster(emb[b], batch["valid"][b]).numpy().astype(np.int32)
            out.append(resize_nearest(lab, (frame.width, frame.height)))
        return out

    def segment(self, frame: RGBDFrame) -> np.ndarray:
        """HxW int32 labels of one frame at its full resolution (nearest upsampling): 0 background, 1..N objects."""
        return self.segment_batch([frame])[0]


def torch_device(name: str) -> torch.device:
    """torch.device of a `--device` value, with a clear error for a CUDA device this machine lacks."""
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"--device {name!r}: not a device: use cpu, cuda or cuda:N") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {name}: no CUDA device available")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s)")
    elif device.type != "cpu":
        raise ConfigError(f"--device {name}: not supported: use cpu, cuda or cuda:N")
    return device
