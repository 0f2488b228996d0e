"""Shared fixtures: seeds, the Agg backend, the ../shared/real_images and LAMMPS skips."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

#: "gw0", "gw1", ... in a worker of ``pytest -n N`` (pytest-xdist), else None
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
if XDIST_WORKER and hasattr(os, "sched_setaffinity"):
    # Each worker keeps to a core of its own, and so do the commands and Dask workers it
    # starts: a run's two DEM threads meet at a spinning barrier every step and crawl when
    # another worker holds the other core (README, Status). "Auto" thread counts then give 1;
    # numba is not imported yet, so it starts with one thread.
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) > 1:
        os.sched_setaffinity(0, {_cores[int(XDIST_WORKER[2:] or 0) % len(_cores)]})
    os.environ["NUMBA_NUM_THREADS"] = "1"


def pytest_collection_modifyitems(config, items):
    """Tests marked ``lammps`` are skipped where the ``lmp`` binary is missing. Under ``pytest
    -n``, tests that need both cores (two DEM threads) are skipped with the command that runs
    them; the README's test command runs them in a second, serial pass."""
    if shutil.which("lmp") is None:
        no_lmp = pytest.mark.skipif(True, reason="LAMMPS binary `lmp` not on PATH (Debian: apt-get install lammps)")
        for item in items:
            if "lammps" in item.keywords:
                item.add_marker(no_lmp)
    if not XDIST_WORKER:
        return
    # a skipif put first: its reason, not that of the tests' own "needs 2 numba threads"
    # (the workers run one numba thread), is the one reported
    skip = pytest.mark.skipif(True, reason="needs both cores to itself, not run under pytest -n: "
                                           "python -m pytest -m both_cores runs it")
    for item in items:
        if "both_cores" in item.keywords:
            item.add_marker(skip, append=False)


PROJECT_ROOT = Path(__file__).resolve().parents[1]
REAL_IMAGES = Path(os.environ.get("RODSHEAR_REAL_IMAGES", PROJECT_ROOT.parent / "shared" / "real_images"))


@pytest.fixture
def real_images() -> Path:
    """Folder of real public photos; the test is skipped where it is absent."""
    if not REAL_IMAGES.is_dir():
        pytest.skip(f"real images not found at {REAL_IMAGES} (set RODSHEAR_REAL_IMAGES to its path)")
    return REAL_IMAGES


@pytest.fixture(scope="module")
def dask_cluster():
    """A two-worker Dask LocalCluster (one single-threaded process per worker) for a module."""
    from pipeline.sweep import local_cluster

    with local_cluster(2) as cluster:
        yield cluster
