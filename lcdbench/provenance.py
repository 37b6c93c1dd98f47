"""Code identity: which code computed a run.

`plugin_code(cls)` is a fingerprint field (a changed plugin makes its stored runs stale): a digest
of the source of the module that defines the plugin and of every module of the same folder that it
imports, directly or through each other (`sad.py` and its kernel `cityblock.py`; a plugin package's
`__init__.py` and the modules it imports), plus the name and version of the distribution that
installed it. A plugin defined outside any file (in a notebook, say) has no source to digest: its
code field says so, and such a run is never taken as current by a later process.

`lcdbench_code()` (a digest of every `.py` of lcdbench and its built-in plugins) and the git commit
are provenance only: recorded in every result, never compared for staleness, because a report's runs
may span lcdbench commits that change no computed number.
"""

from __future__ import annotations

import ast
import functools
import sys
import uuid
from pathlib import Path
from typing import Any

from .hashing import bytes_digest

#: Unique to this process: the code field of a plugin without a source file never matches a
#: later process's, so its runs are recomputed rather than trusted.
_PROCESS = uuid.uuid4().hex[:12]


def plugin_code(obj: Any, distribution: str | None = None) -> str:
    """`<digest>` of a plugin class's (or function's) source, with `@<dist>==<version>` of the
    installing distribution where there is one (`distribution`, e.g. from the plugin's entry
    point, saves looking it up); `unhashable:<module>:<process>` when it has no file."""
    module = sys.modules.get(getattr(obj, "__module__", "") or "")
    path = getattr(module, "__file__", None)
    if module is None or not path or not Path(path).is_file():
        return f"unhashable:{getattr(obj, '__module__', '?')}:{_PROCESS}"
    files = _module_closure(module.__name__, str(Path(path).resolve()))
    code = bytes_digest(*(f"{rel}\0".encode() + Path(f).read_bytes() for rel, f in files))
    dist = distribution or _distribution(module.__name__)
    return f"{code}@{dist}" if dist else code


@functools.lru_cache(maxsize=None)
def _module_closure(name: str, path: str) -> tuple[tuple[str, str], ...]:
    """(path relative to the plugin's folder, absolute path) of the module and of every module of
    its folder (or below) that it imports, transitively, sorted."""
    folder = Path(path).parent
    package = name if Path(path).name == "__init__.py" else name.rpartition(".")[0]
    seen: dict[str, str] = {}
    todo = [(name, path)]
    while todo:
        mod, file = todo.pop()
        if file in seen.values():
            continue
        seen[mod] = file
        if not package:
            break  # a top-level single-file module: its folder is site-packages, not its own
        for dep in _imports(mod, file):
            if not (dep == package or dep.startswith(package + ".")):
                continue
            dep_file = _module_file(dep, package, folder)
            if dep_file and dep_file not in seen.values():
                todo.append((dep, dep_file))
    return tuple(sorted((str(Path(f).relative_to(folder)), f) for f in seen.values()))


def _imports(module: str, path: str) -> list[str]:
    """Absolute names of the modules `path` imports (relative imports resolved; for
    `from X import y`, both X and X.y, since y may be a submodule)."""
    try:
        tree = ast.parse(Path(path).read_bytes(), filename=path)
    except (SyntaxError, ValueError):
        return []
    is_pkg = Path(path).name == "__init__.py"
    anchor = module if is_pkg else module.rpartition(".")[0]
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = anchor.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                stem = ".".join(p for p in [*base, node.module or ""] if p)
            else:
                stem = node.module or ""
            if stem:
                out.append(stem)
                out.extend(f"{stem}.{a.name}" for a in node.names if a.name != "*")
    return out


def _module_file(name: str, package: str, folder: Path) -> str | None:
    """The source file of module `name` of `package` (whose files lie in `folder`), found on disk
    without importing anything: `folder/a/b.py` or `folder/a/b/__init__.py` for `package.a.b`."""
    rel = name[len(package):].lstrip(".")
    base = folder.joinpath(*rel.split(".")) if rel else folder
    for f in (base.with_suffix(".py") if rel else None, base / "__init__.py"):
        if f is not None and f.is_file():
            return str(f.resolve())
    return None


@functools.lru_cache(maxsize=None)
def _distribution(module: str) -> str | None:
    """`name==version` of the distribution that installed the top-level package of `module`."""
    from importlib.metadata import PackageNotFoundError, packages_distributions, version

    top = module.partition(".")[0]
    for dist in packages_distributions().get(top, []):
        try:
            return f"{dist}=={version(dist)}"
        except PackageNotFoundError:
            continue
    return None


@functools.lru_cache(maxsize=None)
def lcdbench_code() -> str:
    """Digest of every `.py` of the lcdbench package and its built-in plugin folders (provenance)."""
    root = Path(__file__).resolve().parent
    folders = [root] + [p for p in (root.parent / "descriptors", root.parent / "protocols") if p.is_dir()]
    files = sorted({f.resolve() for d in folders for f in d.rglob("*.py")})
    base = root.parent
    return bytes_digest(*(f"{f.relative_to(base) if f.is_relative_to(base) else f.name}\0".encode() + f.read_bytes()
                          for f in files))


def provenance() -> dict[str, Any]:
    """lcdbench's own code digest and git commit, for the result envelope."""
    from .result import git_commit

    return {"lcdbench_code": lcdbench_code(), "lcdbench_commit": git_commit()}
