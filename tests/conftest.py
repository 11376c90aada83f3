"""Shared fixtures: the real LM-O data (read-only, from ../shared) and small generated objects."""
from __future__ import annotations

import builtins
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


class RunsShell:
    """Unpickling this runs ``touch MARKER`` (what a malicious checkpoint does)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class RunsPython:
    """Unpickling this runs Python code that creates MARKER."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return builtins.exec, (f"open({str(self.marker)!r}, 'w').close()",)


#: checkpoint-shaped dicts of which one value runs code: (the other keys, the key of the payload)
EVIL_SHAPES = {"python-in-checkpoint": ({"model": {}, "obj_ids": [1], "objects": []}, "model_config"),
               "python-texture": ({"field": {}, "frame": {}}, "field_config")}


def _write_evil(path: Path, marker: Path, how: str = "shell") -> Path:
    """A malicious .pt at ``path`` whose unpickling creates ``marker``: a torch file of one object ("shell"), a
    checkpoint-shaped dict with one such value (EVIL_SHAPES), or a plain pickle, not a torch zip ("raw-pickle")."""
    import pickle

    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    if how == "shell":
        torch.save(RunsShell(marker), path)
    elif how in EVIL_SHAPES:
        rest, key = EVIL_SHAPES[how]
        torch.save({**rest, key: RunsPython(marker)}, path)
    else:
        with open(path, "wb") as f:
            pickle.dump(RunsShell(marker), f, protocol=2)
    return path


@pytest.fixture
def write_evil():
    """_write_evil: the malicious checkpoints of the loaders' tests."""
    return _write_evil
