"""Fixtures of the bake tests: small generated meshes and one bake shared by the
export tests (tiny sizes: the tests run on one core)."""
from __future__ import annotations

import pytest
import trimesh

from texpose.bake import BakeConfig, bake_field
from texpose.geometry.mesh import Mesh

from .helpers import analytic_field, to_mesh


@pytest.fixture(scope="session")
def sphere() -> Mesh:
    return to_mesh(trimesh.creation.icosphere(subdivisions=3, radius=40.0))


@pytest.fixture(scope="session")
def box() -> Mesh:
    return to_mesh(trimesh.creation.box(extents=(60.0, 40.0, 30.0)))


@pytest.fixture(scope="session")
def baked_sphere(tmp_path_factory, sphere):
    """The sphere baked with the analytic field at 256^2 (every sub-texel queried), every format exported."""
    out = tmp_path_factory.mktemp("bake")
    res = bake_field(sphere, analytic_field, BakeConfig(resolution=256, supersample_mode="full", progress=False), out,
                     obj_id=3)
    return res, out
