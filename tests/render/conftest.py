"""Fixtures of the render tests: generated meshes, LM-O paths, a tiny-job factory.

Blender runs only in worker subprocesses (texpose.render.runner); the tests
themselves never import bpy. Sizes and samples are tiny: labels do not depend
on the sample count (they are point samples at pixel centres).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

LMO = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "lmo"


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    assert (LMO / "models" / "obj_000009.ply").is_file(), f"LM-O data missing at {LMO}"
    return LMO.resolve()


@pytest.fixture(scope="session")
def gen_mesh_path(tmp_path_factory) -> Path:
    """A generated, non-convex, vertex-coloured model in mm (a capsule fused with a box)."""
    d = tmp_path_factory.mktemp("models")
    a = trimesh.creation.capsule(height=60.0, radius=20.0, count=[16, 16])
    b = trimesh.creation.box((70.0, 20.0, 20.0))
    b.apply_translation((20.0, 0.0, 25.0))
    m = trimesh.util.concatenate([a, b])
    rng = np.random.default_rng(0)
    m.visual.vertex_colors = np.concatenate([rng.integers(30, 255, (len(m.vertices), 3)),
                                             np.full((len(m.vertices), 1), 255)], 1).astype(np.uint8)
    p = d / "obj_000100.ply"
    m.export(p)
    return p


@pytest.fixture(scope="session")
def bg_folder(tmp_path_factory) -> Path:
    """Generated background photos (smooth colour gradients)."""
    import cv2

    d = tmp_path_factory.mktemp("backgrounds")
    for i in range(3):
        y, x = np.mgrid[0:90, 0:120]
        img = np.stack([(x * 2 + 40 * i) % 256, (y * 2) % 256, np.full_like(x, 60 * i)], -1).astype(np.uint8)
        cv2.imwrite(str(d / f"bg{i}.png"), img)
    return d


@pytest.fixture
def tiny_job(tmp_path):
    """Factory: a job dict with tiny settings, overridable by keyword."""
    def make(objects, **kw):
        d = {"objects": objects, "out_dir": str(tmp_path / kw.pop("name", "out")), "num_frames": 3, "seed": 7,
             "camera": {"width": 96, "height": 80, "cam_K": [110.0, 0.0, 47.3, 0.0, 112.0, 39.6, 0.0, 0.0, 1.0]},
             "pose": {"random": {"distance_mm": [350.0, 500.0]}},
             "render": {"samples": 2, "threads": 1}}
        for k, v in kw.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                d[k] = {**d[k], **v}
            else:
                d[k] = v
        return d
    return make


def pytest_configure(config):
    os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session", autouse=True)
def _mesh_cache(tmp_path_factory):
    """Parsed-model cache of the session (workers inherit it), not the user's ~/.cache."""
    old = os.environ.get("TEXPOSE_CACHE")
    os.environ["TEXPOSE_CACHE"] = str(tmp_path_factory.mktemp("texpose_cache"))
    yield
    if old is None:
        os.environ.pop("TEXPOSE_CACHE", None)
    else:
        os.environ["TEXPOSE_CACHE"] = old
