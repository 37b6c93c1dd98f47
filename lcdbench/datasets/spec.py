"""The option syntax shared by recording datasets: `--dataset NAME:PATH[,KEY=VALUE...]`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ConfigError

#: Values of the `frame=` option of datasets that read pose files (datasets/pose_frames.py).
POSE_FRAMES = ("auto", "camera", "lidar")


def split_spec(what: str, arg: str | None, known: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """`PATH[,KEY=VALUE...]` into the path and the options merged over `known`'s defaults;
    `tolerance` (seconds) and `frame` (POSE_FRAMES) are checked where `known` has them."""
    if not arg:
        raise ConfigError(f"{what} dataset needs a path: --dataset {what}:PATH[,KEY=VALUE...]")
    path, *items = arg.split(",")
    opts = dict(known)
    for item in items:
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise ConfigError(f"{what} dataset: unknown option {item!r} (known: {', '.join(known)})")
        opts[key] = val.strip()
    if opts.get("tolerance") is not None:
        try:
            opts["tolerance"] = float(opts["tolerance"])
        except ValueError:
            raise ConfigError(f"{what} dataset: tolerance must be a number of seconds, got {opts['tolerance']!r}") from None
        if not opts["tolerance"] >= 0:
            raise ConfigError(f"{what} dataset: tolerance must be >= 0")
    if "frame" in known and opts["frame"] not in POSE_FRAMES:
        raise ConfigError(f"{what} dataset: frame must be one of {', '.join(POSE_FRAMES)}, got {opts['frame']!r}")
    return Path(path).expanduser(), opts
