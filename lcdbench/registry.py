"""Plugin registry over entry points: built-ins register exactly as third-party packages do.

Nothing is imported until a plugin is loaded by name, so listing plugins stays light.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from .errors import LcdError, PluginError

#: Plugin kind -> entry-point group.
GROUPS = {
    "descriptor": "lcdbench.descriptors",
    "matcher": "lcdbench.matchers",
    "dataset": "lcdbench.datasets",
}


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin: its kind, name, target `module:attr` and distribution."""

    kind: str
    name: str
    target: str
    distribution: str


def closest(name: str, known: list[str]) -> str:
    """`" (did you mean 'x'?)"` for the closest known name, or an empty string."""
    m = difflib.get_close_matches(name, known, n=1, cutoff=0.4)
    return f" (did you mean {m[0]!r}?)" if m else ""


def _entry_points(kind: str) -> dict[str, EntryPoint]:
    if kind not in GROUPS:
        raise PluginError(f"unknown plugin kind {kind!r}; known: {', '.join(GROUPS)}")
    eps: dict[str, EntryPoint] = {}
    for ep in entry_points(group=GROUPS[kind]):
        eps.setdefault(ep.name, ep)
    return eps


def names(kind: str) -> list[str]:
    """Sorted names of the plugins of one kind."""
    return sorted(_entry_points(kind))


def list_plugins() -> list[PluginInfo]:
    """Every plugin of every kind, without importing any of them."""
    out = []
    for kind in GROUPS:
        for name, ep in sorted(_entry_points(kind).items()):
            dist = ep.dist.name if ep.dist is not None else "?"
            out.append(PluginInfo(kind, name, ep.value, dist))
    return out


def distribution(kind: str, name: str) -> str | None:
    """`name==version` of the distribution that registers the plugin, or None (unknown plugin,
    or an entry point without one)."""
    ep = _entry_points(kind).get(name)
    if ep is None or ep.dist is None:
        return None
    return f"{ep.dist.name}=={ep.dist.version}"


def load(kind: str, name: str) -> Any:
    """The class (or factory) registered under `name`; unknown names list the known ones."""
    eps = _entry_points(kind)
    if name not in eps:
        known = sorted(eps)
        raise PluginError(
            f"unknown {kind} {name!r}{closest(name, known)}; known: {', '.join(known) or '(none)'}"
        )
    try:
        return eps[name].load()
    except ImportError as e:
        raise PluginError(f"{kind} {name!r} ({eps[name].value}) failed to import: {e}") from e


def create(kind: str, name: str, conf: dict | None = None) -> Any:
    """An instance of the named plugin built with `conf`; a plugin that fails to construct
    (anything but an LcdError) is a one-line PluginError naming it."""
    cls = load(kind, name)
    try:
        return cls(conf)
    except LcdError:
        raise
    except Exception as e:  # noqa: BLE001 - third-party code: any failure is one clear error
        raise PluginError(f"{kind} {name!r} could not be created: {type(e).__name__}: {e}") from e


def create_dataset(spec: str) -> Any:
    """A dataset from a `--dataset` spec: `name` or `name:ARG`."""
    name, _, arg = spec.partition(":")
    return load("dataset", name)(arg or None)
