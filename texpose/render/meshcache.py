"""Parsed models cached as .npz files: parsing an ascii BOP PLY takes ~1 s per model here, and every
shard process would otherwise repeat it. The cache is shared by all jobs (:func:`mesh_cache_dir`:
$TEXPOSE_CACHE/meshes, else ~/.cache/texpose/meshes; a job's OUT/.mesh_cache only where neither can be
written); an entry is keyed by the model's path, size, mtime and units, so an edited model is parsed again."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from ..data.io import atomic_path
from ..geometry.mesh import Mesh, load_mesh

_FIELDS = ("vertices", "faces", "vertex_normals", "vertex_colors", "uv", "texture")


def mesh_cache_dir(job) -> Path:
    """The cache folder for ``job`` (a :class:`~texpose.render.spec.JobSpec`), absolute: the Blender
    workers run in another folder than the job's process and must find the same entries."""
    base = os.environ.get("TEXPOSE_CACHE") or str(Path.home() / ".cache" / "texpose")
    d = Path(base).absolute() / "meshes"
    try:
        d.mkdir(parents=True, exist_ok=True)
        if os.access(d, os.W_OK):
            return d
    except OSError:
        pass
    return Path(job.out_path).absolute() / ".mesh_cache"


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
