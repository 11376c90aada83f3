"""Parsed models cached as .npz next to a job's outputs: parsing an ascii BOP PLY
takes ~1 s per model here, and every shard process would otherwise repeat it."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..data.io import atomic_path
from ..geometry.mesh import Mesh, load_mesh

_FIELDS = ("vertices", "faces", "vertex_normals", "vertex_colors", "uv", "texture")


def _key(path: Path, units: str) -> str:
    st = path.stat()
    h = hashlib.sha1(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{units}".encode()).hexdigest()[:16]
    return f"{path.stem}_{h}.npz"


def load_mesh_cached(path: str | Path, units: str = "mm", cache_dir: str | Path | None = None) -> Mesh:
    """:func:`texpose.geometry.mesh.load_mesh`, through an .npz cache in ``cache_dir``
    (keyed by path, size, mtime and units; written atomically)."""
    path = Path(path)
    if cache_dir is None:
        return load_mesh(path, units=units)
    cache = Path(cache_dir) / _key(path, units)
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                arrs = {k: (z[k] if k in z.files else None) for k in _FIELDS}
            return Mesh(arrs["vertices"], arrs["faces"], arrs["vertex_normals"], arrs["vertex_colors"],
                        arrs["uv"], arrs["texture"], path)
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry: parse again
    m = load_mesh(path, units=units)
    cache.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(cache) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **{k: getattr(m, k) for k in _FIELDS if getattr(m, k) is not None})
    return m
