"""Options and helpers shared by several commands."""

from __future__ import annotations

import click

from .. import defaults
from ..errors import NotImplementedYet

#: The command line this process was started with (recorded in result.json), when run as `lcdbench`.
INVOCATION: str | None = None


def invocation() -> str | None:
    """The command line of this process (`lcdbench ...`), or None when not started as lcdbench."""
    return INVOCATION


dataset_option = click.option(
    "--dataset", default=defaults.DATASET, show_default=True,
    help="Dataset spec: 'sim' (embedded simulator, SIMULATED data), 'kitti:ROOT', 'folder:PATH[,KEY=VALUE...]' "
         "or 'rosbag:PATH[,KEY=VALUE...]' (options: README).",
)

frames_option = click.option(
    "--frames", "-n", default=None, metavar="N|START:STOP[:STEP]",
    help="Use only some frames of each sequence: the first N, or a slice START:STOP[:STEP] (quick runs).",
)


def not_implemented(what: str, issue: int) -> None:
    """Fail honestly for a command a later issue fills in."""
    raise NotImplementedYet(f"{what} is not implemented yet (issue #{issue})")


def parse_settings(items: tuple[str, ...], what: str) -> dict:
    """KEY=VALUE pairs into a conf dict; values are read as JSON when they parse (numbers,
    true/false, lists), else kept as strings."""
    import json

    from ..errors import ConfigError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{what}: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out
