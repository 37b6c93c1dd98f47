"""lcdbench.training: what the BiGAN and OverlapTransformer training share (checkpoint files,
resume checks, the per-epoch CSV)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from lcdbench.errors import ConfigError, WeightsError
from lcdbench.training import check_resumable, load_torch, save_torch, write_history_csv


def test_a_checkpoint_resumes_only_with_the_same_config_and_data(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pt"
    save_torch(path, {"format": "fmt-1", "config": {"lr": 0.1}, "data_hash": "abc", "epoch": 3})
    st = load_torch(path, "fmt-1", "test checkpoint")
    assert st["epoch"] == 3
    check_resumable(path, st, {"lr": 0.1}, "abc")  # same: no error
    with pytest.raises(ConfigError, match=r"checkpoint\.pt: checkpoint was trained with \{'lr': 0\.1\}"):
        check_resumable(path, st, {"lr": 0.2}, "abc")
    with pytest.raises(ConfigError, match="checkpoint.pt: checkpoint's training data hash abc differs from xyz"):
        check_resumable(path, st, {"lr": 0.1}, "xyz")


def test_other_files_are_one_clear_error(tmp_path: Path) -> None:
    other = save_torch(tmp_path / "other.pt", {"format": "fmt-0"})
    with pytest.raises(WeightsError, match=r"other\.pt: not an lcdbench test checkpoint \(format 'fmt-1' expected\)"):
        load_torch(other, "fmt-1", "test checkpoint")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(WeightsError, match=r"junk\.pt: not a readable test checkpoint"):
        load_torch(junk, "fmt-1", "test checkpoint")


def test_history_csv_has_every_column_any_epoch_has(tmp_path: Path) -> None:
    rows = [{"epoch": 1, "loss": 0.5, "lr": 0.1}, {"epoch": 2, "loss": 0.25, "heldout_recall_at_1": 0.125}]
    path = write_history_csv(rows, tmp_path / "curves.csv")
    with path.open() as f:
        got = list(csv.DictReader(f))
    assert list(got[0]) == ["epoch", "loss", "lr", "heldout_recall_at_1"]
    assert got[0]["heldout_recall_at_1"] == "" and got[1] == {"epoch": "2", "loss": "0.25", "lr": "", "heldout_recall_at_1": "0.125"}
