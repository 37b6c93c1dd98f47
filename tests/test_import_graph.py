"""The house has no import cycles, lazy imports inside functions included (`pydeps`-style, from
the sources): a cycle hides an order dependence that the first caller of a module decides."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: Source folders and the package each installs as.
ROOTS = ((REPO / "lcdbench", "lcdbench"), (REPO / "descriptors", "lcdbench.descriptors"),
         (REPO / "protocols", "lcdbench.protocols"))


def modules() -> dict[str, Path]:
    """Module name -> source file of every module of lcdbench and its built-in plugins."""
    out = {}
    for base, pkg in ROOTS:
        for f in base.rglob("*.py"):
            parts = list(f.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = f
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The lcdbench modules `name` imports anywhere in its source. `from P import x` is an edge to
    P.x when that is a module, else to P (x is then an attribute of P)."""
    anchor = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = anchor.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                stem = ".".join(p for p in [*base, node.module or ""] if p)
            else:
                stem = node.module or ""
            for a in node.names:
                out.add(f"{stem}.{a.name}" if f"{stem}.{a.name}" in known else stem)
    return {m for m in out if m in known and m != name}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every back edge of a depth-first search, as the cycle it closes."""
    state: dict[str, int] = {}
    found: list[list[str]] = []

    def visit(u: str, stack: list[str]) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    return found


def test_no_import_cycles() -> None:
    known = modules()
    graph = {m: imports(m, f, known) for m, f in known.items()}
    assert len(graph) > 100 and graph["lcdbench.pipeline"]  # the scan found the house
    assert cycles(graph) == []


def test_the_check_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_module_map_names_every_module() -> None:
    """lcdbench/__init__.py's map of the package matches the tree: every module and subpackage
    is named there, and nothing that does not exist."""
    import re

    import lcdbench

    doc = lcdbench.__doc__ or ""
    named = set(re.findall(r"(?<![\w./])([a-z_]+\.py|[a-z_]+/)", doc))
    base = REPO / "lcdbench"
    tree = {p.name for p in base.glob("*.py") if p.name != "__init__.py"}
    tree |= {p.name + "/" for p in base.iterdir() if (p / "__init__.py").is_file()}
    assert tree - named == set(), "missing from the module map"
    assert named - tree == set(), "named in the module map but not in the tree"
