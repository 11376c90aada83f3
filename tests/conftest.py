"""Shared fixtures: the real LM-O data (read-only, from ../shared) and small generated objects."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()

# tests must not oversubscribe the cores: `make test` runs them in pytest-xdist workers (one per core, each
# single-threaded: most tests are small, so two of them at once use two cores better than one with two threads)
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 2) // _workers)))


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    assert (LMO / "camera.json").is_file(), f"LM-O test data missing at {LMO} (expected ../shared/data/lmo)"
    return LMO


@pytest.fixture(scope="session")
def lmo(lmo_root):
    from texpose.data import BopDataset

    return BopDataset(lmo_root)


@pytest.fixture(scope="session")
def lmo_scene(lmo):
    return lmo.scene(2)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def load_script():
    """``load_script("benchmarks/pose_modes.py")``: a repo script (not a package module) as a module."""
    def load(relpath: str):
        path = REPO / relpath
        spec = importlib.util.spec_from_file_location(f"script_{path.stem}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
