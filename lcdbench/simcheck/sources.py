"""The digest of the code that determines simulated scans and poses.

`SIM_VERSION` (lcdbench.sim.config) is in every simulated sequence's identity and scan-cache key,
but the simulator's code and module constants are not, so a change to them must come with a
version bump. `config.SIM_SOURCE_DIGEST` records the digest of that code as of the last bump, and
`tests/test_sim_sources.py` fails when the two differ: the developer then bumps `SIM_VERSION` (or
shows that the scans and poses are unchanged) and records the new digest.

The digest covers the syntax tree of each file, not its text: comments, docstrings (and any other
bare string statement), blank lines and line breaks do not change it, so a comment-only edit
needs no new digest (and no version bump, which would make every researcher simulate their
cached scans again). The assignment of `SIM_SOURCE_DIGEST`
itself is left out. Fields that are None or empty are skipped, so the digest is the same on every
Python version whose parser gives the same tree (3.10 and later).
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

#: Files, relative to the lcdbench package folder, whose code determines simulated scans and
#: poses: the simulator and the `sim` dataset (frame noise seeds, the moving boxes in range).
SCAN_SOURCES = ("sim/**/*.py", "datasets/sim.py")
#: The name of the recorded digest, an assignment in sim/config.py that the digest leaves out.
DIGEST_NAME = "SIM_SOURCE_DIGEST"


def package_root() -> Path:
    """The folder of the installed lcdbench package."""
    return Path(__file__).resolve().parents[1]


def source_files(root: Path | None = None) -> list[Path]:
    """The files of SCAN_SOURCES under `root` (default: the installed package), sorted."""
    root = package_root() if root is None else Path(root)
    return sorted({p for pattern in SCAN_SOURCES for p in root.glob(pattern) if p.is_file()})


def _is_bare_string(stmt: ast.stmt) -> bool:
    return isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str)


def _is_digest_assignment(stmt: ast.stmt) -> bool:
    targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target] if isinstance(stmt, ast.AnnAssign) else []
    return any(isinstance(t, ast.Name) and t.id == DIGEST_NAME for t in targets)


def _canonical(node: object) -> object:
    """A plain-data form of a syntax tree without docstrings, positions or empty fields."""
    if isinstance(node, ast.AST):
        fields = []
        for name in node._fields:
            value = getattr(node, name, None)
            if isinstance(value, list) and value and isinstance(value[0], ast.stmt):
                value = [s for s in value if not _is_bare_string(s) and not _is_digest_assignment(s)]
            if value is None or (isinstance(value, list) and not value):
                continue
            fields.append((name, _canonical(value)))
        return (type(node).__name__, tuple(fields))
    if isinstance(node, list):
        return tuple(_canonical(v) for v in node)
    return (type(node).__name__, repr(node))


def file_digest(path: Path) -> str:
    """Digest of one Python file's code (comments, docstrings and layout left out)."""
    tree = ast.parse(Path(path).read_text(encoding="utf-8"), filename=str(path))
    return hashlib.sha256(repr(_canonical(tree)).encode()).hexdigest()


def source_digest(root: Path | None = None) -> str:
    """Digest of the code of SCAN_SOURCES under `root` (default: the installed package): 16 hex
    digits over each file's relative path and file_digest()."""
    root = package_root() if root is None else Path(root)
    h = hashlib.sha256()
    for path in source_files(root):
        h.update(f"{path.relative_to(root).as_posix()}\0{file_digest(path)}\n".encode())
    return h.hexdigest()[:16]
