"""`lcdbench list NAME`: a plugin's parameters, defaults and meanings from its own declaration."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest
from click.testing import CliRunner

import lcdbench.registry as registry
from lcdbench.cli import cli
from lcdbench.cli.listing import UNDOCUMENTED, describe_plugin
from lcdbench.descriptor import Descriptor
from lcdbench.registry import PluginInfo

BUILTIN_DESCRIPTORS = [p.name for p in registry.list_plugins() if p.kind == "descriptor" and p.target.startswith("lcdbench.")]


def test_the_builtins_are_found() -> None:
    assert {"sad", "2d", "3d", "mix", "mix-async", "scancontext", "m2dp"} <= set(BUILTIN_DESCRIPTORS)


@pytest.mark.parametrize("name", BUILTIN_DESCRIPTORS)
def test_every_builtin_descriptor_documents_every_parameter(name: str) -> None:
    cls = registry.load("descriptor", name)
    docs = cls.param_docs
    assert set(docs) == set(cls.default_conf), f"{name}: undocumented {set(cls.default_conf) - set(docs)}, " \
                                               f"stale {set(docs) - set(cls.default_conf)}"
    for key, text in docs.items():
        assert text.strip() and "\n" not in text, f"{name}.{key}: not a one-line meaning"


def test_list_name_prints_a_parameter_with_its_default_and_meaning() -> None:
    res = CliRunner().invoke(cli, ["list", "scancontext"])
    assert res.exit_code == 0, res.output
    row = next(ln for ln in res.output.splitlines() if ln.startswith("| num_rings "))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells == ["num_rings", "20", registry.load("descriptor", "scancontext").param_docs["num_rings"]]
    assert "rotation invariant: yes" in res.output
    assert "inputs: scan" in res.output
    assert UNDOCUMENTED not in res.output


def test_list_name_shows_descriptor_facts() -> None:
    res = CliRunner().invoke(cli, ["list", "mix"])
    assert res.exit_code == 0, res.output
    assert "inputs: top_view, voxels" in res.output
    assert "rotation invariant: no" in res.output
    assert "voxel_shape=[32, 32, 16]" in res.output
    assert "| weights " in res.output and "| null " in res.output


def test_list_name_works_for_matchers_and_datasets() -> None:
    res = CliRunner().invoke(cli, ["list", "nearest"])
    assert res.exit_code == 0, res.output
    assert res.output.startswith("matcher 'nearest'")
    assert "| rwindow " in res.output and "| 10 " in res.output
    res = CliRunner().invoke(cli, ["list", "sim"])
    assert res.exit_code == 0, res.output
    assert res.output.startswith("dataset 'sim'") and "simulator" in res.output


def test_unknown_name_is_one_line_exit_2_with_a_suggestion() -> None:
    res = CliRunner().invoke(cli, ["list", "scancontex"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("lcdbench: error:"), res.output
    assert "'scancontext'" in lines[0]


def test_list_without_name_lists_everything() -> None:
    res = CliRunner().invoke(cli, ["list"])
    assert res.exit_code == 0, res.output
    for name in ("scancontext", "seqslam", "kitti", "T10_R1.5"):
        assert name in res.output


class _ThirdParty(Descriptor):
    """A third-party descriptor that documents one of its two parameters."""

    name = "third"
    inputs = ("points",)
    default_conf: ClassVar[dict[str, Any]] = {"bins": 12, "radius_m": None}
    param_docs: ClassVar[dict[str, str]] = {"bins": "histogram bins"}
    rotation_invariant = True

    def _describe(self, maps):
        return np.zeros((len(maps), 1), np.float32)


class _Folderish:
    """A dataset that declares its spec options."""

    spec_options: ClassVar[dict[str, Any]] = {"poses": "poses.txt", "tolerance": 0.05}
    param_docs: ClassVar[dict[str, str]] = {"poses": "trajectory file in the folder"}


def test_third_party_plugins_get_it_for_free(monkeypatch) -> None:
    classes = {"third": _ThirdParty, "folderish": _Folderish}
    monkeypatch.setattr(registry, "load", lambda kind, name: classes[name])
    out = describe_plugin(PluginInfo("descriptor", "third", "pkg.mod:Third", "pkg"))
    rows = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")] for ln in out.splitlines()
            if ln.startswith("| ") and not ln.startswith("| parameter")}
    assert rows["bins"] == ["bins", "12", "histogram bins"]
    assert rows["radius_m"] == ["radius_m", "null", UNDOCUMENTED]
    assert "inputs: points" in out and "rotation invariant: yes" in out
    assert "documents one of its two parameters" in out
    out = describe_plugin(PluginInfo("dataset", "folderish", "pkg.mod:F", "pkg"))
    assert "--dataset folderish:ARG,KEY=VALUE" in out
    assert "| tolerance " in out and "| 0.05 " in out and UNDOCUMENTED in out
    assert "declares its spec options" in out


def test_listing_a_bigan_descriptor_does_not_import_torch() -> None:
    import subprocess
    import sys

    code = ("import sys; from lcdbench.cli import cli; cli(['list', 'mix'], standalone_mode=False); "
            "print(sorted(m for m in ('torch', 'open3d', 'numba') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "[]"
