"""Pseudo-labels of an adaptation's views, computed once per run (or per fusion round).

Sources (`AdaptConfig.pseudo_labels`):
- "network": the teacher's mean-shift clusters of each view (paper: the network being trained; with a
  frozen teacher they do not change, so they are computed once here);
- "geometric": the geometric segmentation of each view's own depth (table plane + 3D clustering);
- "fused": the teacher's clusters and the geometric segments of every frame, fused over the whole video
  in 3D with the pose source's trajectory (`mvss_geo.label_fusion`) and rendered back into each view;
- "oracle": the ground-truth labels (a diagnostic ceiling of the recipe, not label-free).
Label values: 0 background, 1.. objects, -1 ignored.
"""
from __future__ import annotations

import io
import logging
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from adapt.clustering import mean_shift_cluster
from adapt.mvss.config import AdaptConfig
from adapt.mvss.pseudo import geometric_pseudo_labels
from mvss_geo.errors import ConfigError, DataError
from mvss_geo.io_utils import atomic_write_bytes

log = logging.getLogger(__name__)

Key = tuple[int, int]


def is_cached(config: AdaptConfig) -> bool:
    """Whether the pseudo-labels are fixed between (fusion) rounds rather than recomputed every step."""
    return config.pseudo_labels != "network" or config.teacher == "frozen"


def ignore_raised_background(labels: np.ndarray, height: Optional[np.ndarray], above_m: float) -> np.ndarray:
    """Background pixels more than `above_m` above the view's plane become -1 (objects the teacher missed)."""
    if above_m <= 0 or height is None:
        return labels
    with np.errstate(invalid="ignore"):
        raised = np.isfinite(height) & (height > above_m)
    out = labels.copy()
    out[(out == 0) & raised] = -1
    return out


@torch.no_grad()
def network_clusters(views: dict, network: torch.nn.Module, clustering, seed: int, batch: int = 8) -> dict[Key, np.ndarray]:
    """Mean-shift clusters of every view's embeddings (network in eval mode; seeded per frame)."""
    opts = clustering.to_dict()
    opts.pop("seed", None)
    was_training = network.training
    network.eval()
    keys = sorted(views)
    out = {}
    try:
        for s in range(0, len(keys), batch):
            ks = keys[s:s + batch]
            emb = network(torch.stack([views[k].rgb for k in ks]), torch.stack([views[k].xyz for k in ks]))
            for j, k in enumerate(ks):
                out[k] = mean_shift_cluster(emb[j], views[k].valid, seed=_frame_seed(seed, k), **opts).numpy()
    finally:
        network.train(was_training)
    return out


def geometric_segments(views: dict, seed: int, **segmenter_options) -> dict[Key, np.ndarray]:
    return {k: geometric_pseudo_labels(v.depth, v.K, seed=_frame_seed(seed, k) % 2**31, **segmenter_options)
            for k, v in views.items()}


def compute_labels(config: AdaptConfig, views: dict, network: torch.nn.Module, clustering, poses,
                   sequences) -> dict[Key, np.ndarray]:
    """The pseudo-labels of every view for the configured source (see the module docstring)."""
    src = config.pseudo_labels
    if src == "oracle":
        missing = [k for k, v in views.items() if v.labels is None]
        if missing:
            raise ConfigError(f"pseudo_labels 'oracle' needs ground-truth labels; frame {missing[0][1]} of "
                              f"sequence {missing[0][0]} has none")
        return {k: v.labels for k, v in views.items()}
    if src == "geometric":
        return geometric_segments(views, config.seed)
    if src == "network":
        lab = network_clusters(views, network, clustering, config.seed)
        return {k: ignore_raised_background(l, views[k].height, config.background_ignore_above_m)
                for k, l in lab.items()}
    if src == "fused":
        return fused_labels(config, views, network, clustering, poses)
    raise ConfigError(f"unknown pseudo-label source {src!r}")


def fused_labels(config: AdaptConfig, views: dict, network, clustering, poses) -> dict[Key, np.ndarray]:
    """Per sequence: the segments of every view (`config.fused_segments`: the teacher's clusters, the
    geometric ones, or both, each view contributing once per source) fused in one voxel map with the
    pose source's trajectory (mvss_geo.label_fusion), then rendered back into every view at the
    network size. Views whose pose is flagged unreliable render as ignore."""
    from mvss_geo.label_fusion import FusionConfig, LabelFusion

    trajectories = getattr(poses, "trajectories", {})
    sources = []
    if config.fused_segments in ("network", "both"):
        sources.append(network_clusters(views, network, clustering, config.seed))
    if config.fused_segments in ("geometric", "both"):
        sources.append(geometric_segments(views, config.seed))
    fcfg = FusionConfig.from_dict(config.fusion_options)
    out: dict[Key, np.ndarray] = {}
    for s in sorted({k[0] for k in views}):
        if s not in trajectories:
            raise ConfigError(f"pseudo_labels 'fused' needs a trajectory of sequence {s}; pose source "
                              f"{config.pose!r} gives none (use a tracked or gt pose source)")
        traj = trajectories[s]
        keys = sorted(k for k in views if k[0] == s)
        fusion = LabelFusion(fcfg)
        for k in keys:
            if not traj.valid[k[1]]:
                continue
            for lab in sources:
                fusion.add(views[k].depth, views[k].K, traj.T_world_cam[k[1]], lab[k], index=k[1])
        fused = fusion.result()
        if fused.empty:
            log.warning("pseudo_labels 'fused': sequence %d: %s", s, fused.reason)
        for k in keys:
            v = views[k]
            lab = fused.render(v.depth, v.K, traj.T_world_cam[k[1]]) if traj.valid[k[1]] else \
                np.full(v.depth.shape, -1, np.int32)
            out[k] = ignore_raised_background(lab.astype(np.int64), v.height, config.background_ignore_above_m)
    if not any((l > 0).any() for l in out.values()):
        raise DataError("pseudo_labels 'fused': the fused map holds no object in any frame (no depth, no reliable "
                        "pose, or no segment seen in enough views)")
    return out


def _frame_seed(seed: int, key: Key) -> int:
    return (seed * 1_000_003 + key[0] * 10_007 + key[1]) % (2**63 - 1)


def save_labels(path: Path, labels: dict[Key, np.ndarray]) -> None:
    keys = sorted(labels)
    buf = io.BytesIO()
    np.savez_compressed(buf, keys=np.array(keys, dtype=np.int64).reshape(-1, 2),
                        labels=np.stack([labels[k].astype(np.int16) for k in keys]))
    atomic_write_bytes(Path(path), buf.getvalue())


def load_labels(path: Path) -> dict[Key, np.ndarray]:
    with np.load(path) as z:
        return {(int(a), int(b)): lab.astype(np.int64) for (a, b), lab in zip(z["keys"], z["labels"])}
