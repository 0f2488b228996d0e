"""Shared fixtures: seeds, the Agg backend, and the ../shared/real_images skip."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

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
