"""Shared fixtures: an isolated cache per test session, progress bars off, the KITTI folder,
reproducible hypothesis examples, a loopback dask cluster."""

from __future__ import annotations

import logging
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
    # Tests measure what they describe; the feature cache has tests of its own, which turn it on.
    os.environ.setdefault("LCDBENCH_FEATURE_CACHE", "0")


@pytest.fixture
def kitti_root() -> Path:
    """The real KITTI test data beside the repository; skips where it is absent."""
    if not (KITTI / "poses" / "00.txt").exists():
        pytest.skip("../shared/kitti is not present")
    return KITTI


@pytest.fixture(scope="module")
def dask_cluster():
    """A running 2-worker dask LocalCluster (one thread each, 3 retries of a task whose worker
    died) that executors connect to by address, like a remote one; one per test module, so that
    workers killed by one module's tests are not another's. Skips where dask is not installed."""
    distributed = pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 3, "logging.distributed": "critical"}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.CRITICAL)
    yield cluster
    cluster.close()


@pytest.fixture
def dask_executor(dask_cluster):
    """A lcdbench DaskExecutor connected to dask_cluster, closed after the test."""
    from lcdbench.executors_dask import DaskExecutor

    executor = DaskExecutor(dask_cluster.scheduler_address)
    yield executor
    executor.close()
