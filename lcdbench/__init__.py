"""lcdbench: a benchmark harness for LiDAR loop-closure detection.

The core (this package) imports neither torch nor open3d at import time; the modules that need
them import them inside their functions.
"""

__version__ = "0.1.0"


def _plugins_beside_a_source_tree() -> None:
    """A source checkout imported in place of a non-editable install (`python -m pytest` from
    the repository root puts the checkout first on sys.path): the built-in plugin folders
    `descriptors/` and `protocols/` sit beside this package instead of inside it, so let the
    package find its subpackages there too. No-op for installed and editable copies."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if not ((root / "pyproject.toml").is_file() and (root / "descriptors" / "__init__.py").is_file()):
        return
    if importlib.util.find_spec(f"{__name__}.descriptors") is None:
        __path__.append(str(root))  # type: ignore[name-defined]


_plugins_beside_a_source_tree()
