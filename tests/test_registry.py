"""The plugin registry finds third-party entry points and explains unknown names."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from lcdbench import registry
from lcdbench.cli import cli
from lcdbench.errors import PluginError

PLUGIN_SRC = '''
import numpy as np
from lcdbench.descriptor import Descriptor


class Mean(Descriptor):
    """Mean of the top view: a test-only third-party descriptor."""

    name = "thirdparty-mean"
    inputs = ("top_view",)

    def _describe(self, maps):
        return maps.top_view.reshape(len(maps), -1).mean(1, keepdims=True)
'''


@pytest.fixture
def third_party(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A distribution `lcdbench-thirdparty` installed only on sys.path, registering one descriptor."""
    (tmp_path / "lcd_thirdparty.py").write_text(PLUGIN_SRC)
    dist = tmp_path / "lcdbench_thirdparty-0.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lcdbench-thirdparty\nVersion: 0.3\n")
    (dist / "entry_points.txt").write_text("[lcdbench.descriptors]\nthirdparty-mean = lcd_thirdparty:Mean\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "thirdparty-mean"
    sys.modules.pop("lcd_thirdparty", None)


def test_third_party_listed_and_loaded(third_party: str) -> None:
    infos = {(p.kind, p.name): p for p in registry.list_plugins()}
    info = infos[("descriptor", third_party)]
    assert info.distribution == "lcdbench-thirdparty"
    cls = registry.load("descriptor", third_party)
    import numpy as np

    from lcdbench.maps import MapBatch

    feats = cls().describe(MapBatch(top_view=np.full((2, 4, 4), 10, np.uint8)))
    assert feats.shape == (2, 1) and feats.dtype == np.float32 and feats[0, 0] == 10.0


def test_third_party_in_cli_list(third_party: str) -> None:
    res = CliRunner().invoke(cli, ["list"])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if third_party in ln)
    assert "descriptor" in line and "lcdbench-thirdparty" in line


def test_unknown_name_lists_known_and_closest(third_party: str) -> None:
    with pytest.raises(PluginError) as e:
        registry.load("descriptor", "thirdparty-maen")
    msg = str(e.value)
    assert "did you mean 'thirdparty-mean'" in msg
    assert "known:" in msg and third_party in msg
    assert "\n" not in msg


def test_unknown_kind() -> None:
    with pytest.raises(PluginError):
        registry.names("widget")


def test_builtins_come_from_lcdbench() -> None:
    for p in registry.list_plugins():
        if p.target.startswith("lcdbench."):
            assert p.distribution == "lcdbench"


def test_a_failing_plugin_is_a_one_line_error_naming_it() -> None:
    import numpy as np

    from lcdbench.descriptor import Descriptor
    from lcdbench.errors import PluginError
    from lcdbench.maps import MapBatch

    class Broken(Descriptor):
        name = "broken"
        inputs = ("top_view",)

        def _describe(self, maps):
            raise ZeroDivisionError("ring height of an empty column")

    with pytest.raises(PluginError, match=r"descriptor 'broken' failed in describe: ZeroDivisionError: ring"):
        Broken().describe(MapBatch(top_view=np.zeros((2, 4, 4), np.uint8)))


def test_list_explains_the_protocols() -> None:
    res = CliRunner().invoke(cli, ["list"])
    assert res.exit_code == 0, res.output
    assert "paper: T1 m, R1 rad, uniform per frame" in res.output
    assert "uniform in [-t, t] metres" in res.output and "d_thresh (m)" in res.output
