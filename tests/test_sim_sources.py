"""lcdbench.sim imports nothing else of lcdbench; its code digest is recorded next to
SIM_VERSION (a change of code or constants must come with a version bump); fingerprints of its
output simulate afresh."""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

from lcdbench.sim import config as C
from lcdbench.simcheck.sources import package_root, source_digest

PACKAGE = "lcdbench"
SIM = "lcdbench.sim"


def _imported(node: ast.AST, package: str) -> list[str]:
    """The dotted names an import statement (or an import_module / __import__ call with a
    literal name) brings in, made absolute; `package` is the importing module's package."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            parts = package.split(".")
            if node.level - 1 >= len(parts):
                return ["<beyond the top package>"]
            base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
        return [f"{base}.{a.name}" for a in node.names]
    if (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)):
        func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        if func in ("import_module", "__import__"):
            name = node.args[0].value
            if name.startswith("."):
                return ["<relative " + name + ">"]
            return [name]
    return []


def outside_imports(folder: Path) -> list[str]:
    """`file:line name` for every import in the .py files of `folder` (the lcdbench.sim package)
    of a module of lcdbench outside lcdbench.sim, or beyond the top package."""
    out = []
    for path in sorted(folder.rglob("*.py")):
        rel = path.relative_to(folder).with_suffix("").parts
        package = ".".join((SIM, *rel[:-1]))
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            for name in _imported(node, package):
                inside = name == SIM or name.startswith(SIM + ".")
                ours = name.split(".")[0] == PACKAGE or name.startswith("<")
                if ours and not inside:
                    out.append(f"{path.name}:{node.lineno} {name}")
    return out


def test_sim_imports_nothing_else_of_lcdbench() -> None:
    """lcdbench.sim stands alone: its KITTI checks live in lcdbench.simcheck, and whatever of
    the rest of lcdbench needs the simulator imports it, never the other way round."""
    assert outside_imports(package_root() / "sim") == []


def test_the_import_check_finds_an_upward_import(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    shutil.copytree(package_root() / "sim", sim, ignore=shutil.ignore_patterns("__pycache__"))
    assert outside_imports(sim) == []
    with open(sim / "city.py", "a") as f:
        f.write("\nfrom ..errors import ConfigError\n")
    with open(sim / "world.py", "a") as f:
        f.write("\ndef _late():\n    import lcdbench.frames\n    from lcdbench.sim import config\n"
                "    from ... import elsewhere\n    return importlib.import_module('lcdbench.maps')\n")
    (sim / "sub").mkdir()
    (sim / "sub" / "inner.py").write_text("from .. import config\nfrom ... import storage\n")
    found = outside_imports(sim)
    assert [f.split(" ", 1)[1] for f in found] == [
        "lcdbench.errors.ConfigError", "lcdbench.storage",
        "lcdbench.frames", "<beyond the top package>", "lcdbench.maps"], found


def test_source_digest_is_recorded_for_this_sim_version() -> None:
    """The code that determines scans and poses is the code SIM_VERSION was set for."""
    got = source_digest()
    assert got == C.SIM_SOURCE_DIGEST, (
        f"the simulator's code changed since SIM_SOURCE_DIGEST was recorded for {C.SIM_VERSION} "
        f"(lcdbench/sim/*.py or lcdbench/datasets/sim.py; comments and docstrings do not count). If the "
        f"change can alter a scan or a pose, bump SIM_VERSION in lcdbench/sim/config.py; if it cannot, "
        f"compare the scans before and after (CONTRIBUTING.md, 'Changing the simulator'). Then set "
        f'SIM_SOURCE_DIGEST = "{got}" there.')


def _copy_sources(root: Path) -> Path:
    src = package_root()
    shutil.copytree(src / "sim", root / "sim", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "datasets").mkdir()
    shutil.copy(src / "datasets" / "sim.py", root / "datasets" / "sim.py")
    return root


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) >= 1, (path, old)
    path.write_text(text.replace(old, new, 1))


def test_digest_ignores_comments_and_docstrings(tmp_path: Path) -> None:
    root = _copy_sources(tmp_path)
    assert source_digest(root) == source_digest()
    _edit(root / "sim" / "config.py", "    n_azimuth: int = 2000\n", "    # a comment\n\n    n_azimuth: int = (\n        2000)  # more\n")
    _edit(root / "sim" / "scenario.py", '"""Hash of the simulator version', '"""A new docstring. Hash of the simulator version')
    _edit(root / "sim" / "world.py", "import numpy as np\n", 'import numpy as np\n\n"""A bare string."""\n')
    _edit(root / "datasets" / "sim.py", "log = logging", "# a remark\nlog = logging")
    _edit(root / "sim" / "config.py", f'SIM_SOURCE_DIGEST = "{C.SIM_SOURCE_DIGEST}"', 'SIM_SOURCE_DIGEST = "0"')
    assert source_digest(root) == source_digest()


@pytest.mark.parametrize("file, old, new", [
    ("sim/config.py", "n_azimuth: int = 2000", "n_azimuth: int = 2001"),  # a dataclass default
    ("sim/city.py", '"camber": 0.1', '"camber": 0.11'),  # a module constant
    ("sim/kernels.py", "tmin <= t_best[r]", "tmin < t_best[r]"),
    ("sim/config.py", f'SIM_VERSION = "{C.SIM_VERSION}"', 'SIM_VERSION = "sim-x"'),
    ("datasets/sim.py", "noise_seed, i)", "noise_seed, i + 1)"),  # the frames' noise seeds
])
def test_digest_changes_with_the_code(tmp_path: Path, file: str, old: str, new: str) -> None:
    root = _copy_sources(tmp_path)
    _edit(root / file, old, new)
    assert source_digest(root) != source_digest()


@pytest.mark.parametrize("new_module", ["extra.py", "sub/extra.py"])
def test_digest_covers_a_new_module(tmp_path: Path, new_module: str) -> None:
    root = _copy_sources(tmp_path)
    (root / "sim" / new_module).parent.mkdir(exist_ok=True)
    (root / "sim" / new_module).write_text("X = 1\n")
    assert source_digest(root) != source_digest()


def test_fingerprint_simulates_afresh(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fingerprint digests freshly cast scans: a stale scan cache does not hide a change."""
    import numpy as np

    from lcdbench.datasets import sim as simds
    from lcdbench.simcheck.fingerprint import sequence_fingerprint

    seq = simds.SimDataset("frames=3").open("01")
    before = sequence_fingerprint(seq, [0, 2])
    assert sequence_fingerprint(seq, [0, 2]) == before
    monkeypatch.setattr(simds, "cached_scan", lambda *a: np.zeros((5, 4), np.float32))
    assert len(seq.points(0)) == 5 and sequence_fingerprint(seq, [0, 2]) == before
    real = simds.SimSequence.simulate

    def moved(self, i: int) -> np.ndarray:
        p = real(self, i)
        if i == 2:
            p[-1, 0] += np.float32(0.01)
        return p

    monkeypatch.setattr(simds.SimSequence, "simulate", moved)
    assert sequence_fingerprint(seq, [0]) == sequence_fingerprint(simds.SimDataset("frames=3").open("01"), [0])
    assert sequence_fingerprint(seq, [0, 2]) != before


def test_simulate_fingerprint_prints_one_line_a_sequence(tmp_path: Path) -> None:
    import re

    from click.testing import CliRunner

    from lcdbench.cli import cli

    res = CliRunner().invoke(cli, ["simulate", "--fingerprint", "--sequence", "03"])
    assert res.exit_code == 0, res.output
    head, *rows = res.output.strip().splitlines()
    assert f"{C.SIM_VERSION}, code {source_digest()};" in head
    assert [r.split()[0] for r in rows] == ["03", "all"]
    assert all(re.fullmatch(r"\S+ +[0-9a-f]{16}", r) for r in rows), rows
    res = CliRunner().invoke(cli, ["simulate", "--fingerprint", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "write nothing" in res.output
