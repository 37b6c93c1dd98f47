"""`lcdbench cache`: what the caches hold, and clearing them."""

from __future__ import annotations

import click

#: Cache kind -> (folder under the cache root, what it holds).
KINDS = {
    "scans": ("scans", "simulated scans (LCDBENCH_SCAN_CACHE=0 turns it off)"),
    "maps": ("maps", "local maps of every viewpoint set"),
    "features": ("features", "descriptor features of every viewpoint set (LCDBENCH_FEATURE_CACHE=0 turns it off)"),
    "rosbag_index": ("rosbag_index", "the cloud stamps of each ROS bag"),
    "odometry": ("odometry", "kiss-icp trajectories of poses=odometry"),
    "truth": ("truth", "scan overlaps of the overlap ground-truth rule (revisit_ov*)"),
}


def _size(path) -> tuple[int, int]:
    files = [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else []
    return len(files), sum(p.stat().st_size for p in files)


@click.group("cache")
def command() -> None:
    """Show or clear lcdbench's caches (under LCDBENCH_CACHE, else $XDG_CACHE_HOME/lcdbench)."""


@command.command("info")
def info() -> None:
    """Entries and size of every cache."""
    from tabulate import tabulate

    from ..storage import cache_dir

    root = cache_dir()
    rows = []
    for kind, (folder, what) in KINDS.items():
        n, size = _size(root / folder)
        rows.append([kind, n, f"{size / 2**20:.1f} MiB", what])
    click.echo(f"cache root: {root}")
    click.echo(tabulate(rows, headers=["cache", "files", "size", "holds"], tablefmt="github"))


@command.command("clear")
@click.argument("kinds", nargs=-1, type=click.Choice([*KINDS, "all"]))
@click.option("--yes", is_flag=True, help="Do not ask for confirmation.")
def clear(kinds: tuple[str, ...], yes: bool) -> None:
    """Delete the named caches (default: all). Results folders are never touched."""
    import shutil

    from ..storage import cache_dir

    chosen = list(KINDS) if not kinds or "all" in kinds else list(dict.fromkeys(kinds))
    root = cache_dir()
    total = sum(_size(root / KINDS[k][0])[1] for k in chosen)
    if not yes:
        click.confirm(f"delete {', '.join(chosen)} under {root} ({total / 2**20:.1f} MiB)?", abort=True)
    for k in chosen:
        shutil.rmtree(root / KINDS[k][0], ignore_errors=True)
    click.echo(f"cleared {', '.join(chosen)} ({total / 2**20:.1f} MiB) under {root}")
