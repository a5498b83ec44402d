"""Pose sources by name.

Built-in geometric backends register with `@register("name")`. Backends of
other packages (the learned `sfm` of `adapt`) are declared as entry points in
the group `odometry.backends` and imported only when that name is asked for,
so this package never imports torch.
"""
from __future__ import annotations

import importlib
import inspect
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Callable, Optional

from mvss_geo.errors import ConfigError

if TYPE_CHECKING:  # odometry.base loads scipy: not needed to list or look up names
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
_REGISTRY: dict[str, Callable[..., "PoseSource"]] = {}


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


def backend_class(name: str) -> Callable[..., "PoseSource"]:
    """The class (or factory) registered as `name`, imported on first use."""
    if name not in _REGISTRY and name in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[name])
    if name not in _REGISTRY:
        for ep in entry_points(group="odometry.backends"):
            if ep.name == name:
                _REGISTRY[name] = ep.load()
                break
    if name not in _REGISTRY:
        raise ConfigError(f"unknown pose backend {name!r}; available: {', '.join(available())}")
    return _REGISTRY[name]


def backend_options(name: str) -> Optional[list[str]]:
    """The keyword options backend `name` takes: its constructor's parameters and, where it passes
    **kwargs on to a base class, that class's (None when they cannot be inspected)."""
    cls = backend_class(name)
    names: list[str] = []
    for klass in (inspect.getmro(cls) if inspect.isclass(cls) else (cls,)):
        init = klass.__dict__.get("__init__") if inspect.isclass(cls) else klass
        if init is None:
            continue
        if init is object.__init__:
            return names
        try:
            params = list(inspect.signature(init).parameters.values())
        except (TypeError, ValueError):
            return None
        names += [p.name for p in params if p.name != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
                  and p.name not in names]
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return names
    return None


def check_options(name: str, options: dict) -> None:
    """ConfigError naming the options backend `name` does not take, with the list of those it does."""
    accepted = backend_options(name)
    unknown = sorted(set(options) - set(accepted)) if accepted is not None else []
    if unknown:
        raise ConfigError(f"pose backend {name!r} takes no option {', '.join(unknown)}; "
                          f"its options: {', '.join(accepted) or 'none'}")


def create(name: str, **options) -> "PoseSource":
    """Instantiate the backend `name` with its options (an option it does not take is a ConfigError)."""
    check_options(name, options)
    return backend_class(name)(**options)
