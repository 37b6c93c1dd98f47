"""Shared fixtures: an isolated cache per test session, progress bars off, the KITTI folder,
reproducible hypothesis examples."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]
KITTI = REPO.parent / "shared" / "kitti"

os.environ.setdefault("LCDBENCH_PROGRESS", "0")

# The same hypothesis examples on every run, so that a CI result can be reproduced (a random
# draw once found a case the properties had asserted too tightly); `--hypothesis-profile=default`
# draws new ones.
settings.register_profile("lcdbench", derandomize=True)
settings.load_profile("lcdbench")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked `slow` (minutes each) run only when asked for with `-m slow`."""
    if "slow" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="slow: run with -m slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep every test's map cache out of the user's cache folder."""
    if "LCDBENCH_CACHE" not in os.environ or os.environ.get("LCDBENCH_TEST_KEEP_CACHE") != "1":
        os.environ["LCDBENCH_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture
def kitti_root() -> Path:
    """The real KITTI test data beside the repository; skips where it is absent."""
    if not (KITTI / "poses" / "00.txt").exists():
        pytest.skip("../shared/kitti is not present")
    return KITTI
