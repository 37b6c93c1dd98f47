"""A non-editable wheel carries the protocol files and puts nothing generic at top level."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    build = tmp_path_factory.mktemp("build")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation", "-q", "-w", str(out)],
        capture_output=True, text=True, timeout=600, cwd=build,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    (whl,) = out.glob("lcdbench-*.whl")
    return zipfile.ZipFile(whl)


def test_top_level_is_only_lcdbench(wheel: zipfile.ZipFile) -> None:
    tops = {n.split("/")[0] for n in wheel.namelist()}
    tops = {t for t in tops if not t.endswith(".dist-info")}
    assert tops == {"lcdbench"}, tops


def test_protocols_are_package_data(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    for p in ("T1_R1", "T10_R1.5", "T0_R0", "revisit"):
        assert f"lcdbench/protocols/{p}.toml" in names
    for f in ("sweep-heading", "sweep-translation", "revisit-grid"):
        assert f"lcdbench/protocols/families/{f}.toml" in names
    assert "lcdbench/descriptors/__init__.py" in names


def test_bundled_weights_are_package_data(wheel: zipfile.ZipFile) -> None:
    weights = sorted((REPO / "descriptors").rglob("weights/*"))
    names = set(wheel.namelist())
    for w in weights:
        if w.is_file():
            rel = "lcdbench/descriptors/" + w.relative_to(REPO / "descriptors").as_posix()
            assert rel in names, rel


def test_entry_points_declared(wheel: zipfile.ZipFile) -> None:
    ep = next(n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt"))
    text = wheel.read(ep).decode()
    assert "[console_scripts]" in text and "lcdbench = lcdbench.cli:main" in text


def test_source_tree_imports_its_plugins_without_an_editable_install() -> None:
    """`python -m pytest` from the repository root against a non-editable install imports the
    in-tree `lcdbench/`, which must still find `lcdbench.descriptors` (issue 15)."""
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    code = (
        "import sys; "
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]; "
        f"sys.path.insert(0, {str(repo)!r}); "
        "import lcdbench.descriptors.sad as s, lcdbench.protocols as p, lcdbench; "
        "print(s.__file__); print(lcdbench.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == str(repo / "descriptors" / "sad.py") and out[1] == str(repo / "lcdbench" / "__init__.py")


def test_every_subpackage_is_in_the_wheel(wheel: zipfile.ZipFile) -> None:
    """A package folder left out of pyproject's list installs nowhere but in editable mode."""
    names = set(wheel.namelist())
    for init in (REPO / "lcdbench").rglob("__init__.py"):
        rel = init.relative_to(REPO).as_posix()
        assert rel in names, f"{rel} missing from the wheel: add its package to pyproject.toml"
