"""Every command answers --help; unfinished commands fail honestly; errors are one line."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from lcdbench import __version__
from lcdbench.cli import cli


def _all_commands(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for name, cmd in group.commands.items():
        out.append((*prefix, name))
        if isinstance(cmd, click.Group):
            out += _all_commands(cmd, (*prefix, name))
    return out


COMMANDS = _all_commands(cli)


def test_expected_commands_exist() -> None:
    top = {c[0] for c in COMMANDS}
    assert {"run", "bench", "report", "train", "simulate", "show", "list"} <= top


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p))
def test_help(path: tuple[str, ...]) -> None:
    res = CliRunner().invoke(cli, [*path, "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage:" in res.output
    assert len(res.output.strip().splitlines()) >= 3


def test_version() -> None:
    res = CliRunner().invoke(cli, ["--version"])
    assert res.exit_code == 0
    assert __version__ in res.output


def test_unknown_protocol_is_one_line_exit_2() -> None:
    res = CliRunner().invoke(cli, ["run", "--descriptor", "sad", "--protocol", "T10_R1.5x"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("lcdbench: error:"), res.output
    assert "Traceback" not in res.output


def test_debug_shows_traceback() -> None:
    res = CliRunner().invoke(cli, ["--debug", "run", "--descriptor", "sad", "--protocol", "nope_protocol"])
    assert res.exit_code != 0
    assert res.exception is not None and not isinstance(res.exception, SystemExit)
