"""Pose sources by name.

Built-in geometric backends register with `@register("name")`. Backends of
other packages (the learned `sfm` of `adapt`) are declared as entry points in
the group `odometry.backends` and imported only when that name is asked for,
so this package never imports torch.
"""
from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Callable

from mvss_geo.errors import ConfigError
from odometry.base import PoseSource

_BUILTIN_MODULES = {
    # name -> module that registers it (imported lazily, so `odometry --help` stays fast)
    "rgbd": "odometry.rgbd",
    "icp": "odometry.icp",
    "kiss": "odometry.kiss",
    "model": "odometry.model",
    "posegraph": "odometry.posegraph",
    "fusion": "odometry.fusion",
}
_REGISTRY: dict[str, Callable[..., PoseSource]] = {}


def register(name: str) -> Callable:
    """Class decorator: make a PoseSource constructible by `create(name, ...)`."""

    def deco(cls):
        _REGISTRY[name] = cls
        cls.name = name
        return cls

    return deco


def available() -> list[str]:
    """Names of every backend that can be created (built-in and plugged in)."""
    names = set(_REGISTRY) | set(_BUILTIN_MODULES)
    names |= {ep.name for ep in entry_points(group="odometry.backends")}
    return sorted(names)


def create(name: str, **options) -> PoseSource:
    """Instantiate the backend `name` with its options."""
    if name not in _REGISTRY and name in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[name])
    if name not in _REGISTRY:
        for ep in entry_points(group="odometry.backends"):
            if ep.name == name:
                _REGISTRY[name] = ep.load()
                break
    if name not in _REGISTRY:
        raise ConfigError(f"unknown pose backend {name!r}; available: {', '.join(available())}")
    return _REGISTRY[name](**options)
