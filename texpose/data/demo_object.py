"""The embedded demo object: a generated mesh with a known ground-truth texture.

An asymmetric rounded blob (about 90 x 70 x 55 mm, BOP conventions: mm, centred) whose
true appearance is a procedural pattern (colour bands, dots and a stripe) stored as
dense vertex colours; its "CAD" version carries the same geometry with the kind of
colours a scanner or an artist gives: a blurred, desaturated, colour-shifted copy.
Learning the texture should recover the true pattern from photos.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .bop import ModelInfo, write_models_info
from .io import atomic_path
from ..geometry.mesh import model_diameter

OBJ_ID = 1


def true_colour(points_m: np.ndarray) -> np.ndarray:
    """Ground-truth albedo (N, 3) in [0, 1] at model points (N, 3) mm of the demo object."""
    p = np.asarray(points_m, dtype=np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    base = np.stack([0.85 + 0.1 * np.sin(x / 9.0), 0.55 + 0.25 * np.sin(y / 7.0 + 1.0),
                     0.2 + 0.15 * np.cos(z / 11.0)], 1)
    # blue bands around z
    band = (np.sin(z / 6.0) > 0.6)[:, None]
    base = np.where(band, np.array([0.15, 0.3, 0.8]), base)
    # dark dots on a lattice over (x, y)
    dots = (((x % 24) - 12) ** 2 + ((y % 24) - 12) ** 2) < 16
    base = np.where(dots[:, None], np.array([0.1, 0.08, 0.08]), base)
    # a white stripe on one side only: breaks the symmetry of the pattern
    stripe = (np.abs(y - 0.4 * x) < 4.0) & (z > 0)
    base = np.where(stripe[:, None], np.array([0.95, 0.95, 0.95]), base)
    return np.clip(base, 0, 1).astype(np.float32)


def demo_geometry(subdivisions: int = 5) -> trimesh.Trimesh:
    """The blob mesh in mm, centred at its box centre (watertight, outward normals)."""
    s = trimesh.creation.icosphere(subdivisions, radius=1.0)
    v = np.asarray(s.vertices).copy()
    # anisotropic scale + smooth bumps: no rotational symmetry
    v *= np.array([45.0, 35.0, 27.0])
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    v += n * (4.0 * np.sin(2.0 * np.arctan2(v[:, 1], v[:, 0]))[:, None] + 3.0 * (v[:, 2:3] > 10) * n[:, 2:3] ** 2)
    v[:, 0] += 0.004 * v[:, 1] ** 2  # bend
    m = trimesh.Trimesh(v, s.faces, process=False)
    m.vertices -= (m.bounds[0] + m.bounds[1]) / 2.0
    return m


def capsule_geometry(subdivisions: int = 4) -> trimesh.Trimesh:
    """A second demo shape (about 110 x 50 x 45 mm, centred): a capsule bent in its plane, flattened on
    one side, with a knob near one end, so that neither its outline nor its surface repeats under any
    rotation (watertight, outward normals)."""
    s = trimesh.creation.capsule(height=70.0, radius=24.0, count=[48, 48])
    s = s.subdivide_loop(max(0, subdivisions - 4)) if subdivisions > 4 else s
    v = np.asarray(s.vertices, dtype=np.float64).copy()
    # the capsule's axis is z: lay it along x and bend it upwards
    v = v[:, [2, 0, 1]]
    v[:, 2] += 0.006 * v[:, 0] ** 2
    v[:, 1] *= np.where(v[:, 1] > 0, 0.8, 1.0)               # one side flatter
    knob = np.exp(-(((v[:, 0] - 30.0) ** 2 + (v[:, 1] + 8.0) ** 2) / 150.0)) * (v[:, 2] > 0)
    v[:, 2] += 9.0 * knob
    m = trimesh.Trimesh(v, s.faces, process=False)
    m.vertices -= (m.bounds[0] + m.bounds[1]) / 2.0
    return m


#: the demo objects by id: the rounded blob (the bake demo's) and the bent capsule
SHAPES = {1: demo_geometry, 2: capsule_geometry}


def cad_colours(mesh: trimesh.Trimesh, rng: np.random.Generator, smooth_iters: int = 12) -> np.ndarray:
    """What the CAD model carries: the true pattern blurred over the surface, desaturated,
    colour-cast and speckled (a scanner's vertex colours). (V, 3) in [0, 1]."""
    c = true_colour(mesh.vertices).astype(np.float64)
    A = trimesh.graph.edges_to_coo(mesh.edges_unique, count=len(mesh.vertices))
    A = (A + A.T).tocsr()
    deg = np.asarray(A.sum(1)).ravel()[:, None]
    for _ in range(smooth_iters):  # blur: neighbour averaging on the mesh graph
        c = 0.5 * c + 0.5 * (A @ c) / np.maximum(deg, 1)
    grey = c.mean(1, keepdims=True)
    c = 0.45 * c + 0.55 * grey                  # desaturate
    c = c * np.array([0.8, 0.95, 1.15]) + 0.08  # cold colour cast
    c += rng.normal(0, 0.02, size=c.shape)      # scanner speckle
    return np.clip(c, 0, 1).astype(np.float32)


@dataclass
class DemoObject:
    cad_path: Path      # BOP models/ PLY with CAD vertex colours
    gt_path: Path       # same geometry, ground-truth vertex colours (for rendering "real" photos)
    models_dir: Path
    diameter: float


def write_demo_object(out_dir: str | Path, seed: int = 0, subdivisions: int = 5) -> DemoObject:
    """Write models/obj_000001.ply (CAD), gt/obj_000001.ply (true texture) and models_info.json."""
    return write_demo_objects(out_dir, [OBJ_ID], seed, subdivisions)[OBJ_ID]


def write_demo_objects(out_dir: str | Path, obj_ids: list[int], seed: int = 0,
                       subdivisions: int = 5) -> dict[int, DemoObject]:
    """Write models/obj_KKKKKK.ply (CAD colours), gt/obj_KKKKKK.ply (the true texture) and
    models/models_info.json for the demo objects ``obj_ids`` (keys of :data:`SHAPES`). Object 1 is
    the same mesh and colours as :func:`write_demo_object` writes for the same seed."""
    out = Path(out_dir)
    unknown = sorted(set(obj_ids) - set(SHAPES))
    if unknown:
        raise ValueError(f"demo objects {unknown} unknown; there are {sorted(SHAPES)}")
    objs, infos = {}, {}
    for oid in obj_ids:
        # object 1 keeps the generator of the seed itself (the bake demo's colours); others their own stream
        rng = np.random.default_rng(seed if oid == OBJ_ID else np.random.SeedSequence(seed, spawn_key=(oid,)))
        m = SHAPES[oid](subdivisions)
        V = np.asarray(m.vertices)
        paths = {}
        for name, cols in (("models", cad_colours(m, rng)), ("gt", true_colour(V))):
            tm = trimesh.Trimesh(V, m.faces, vertex_colors=(cols * 255).round().astype(np.uint8), process=False)
            p = out / name / f"obj_{oid:06d}.ply"
            with atomic_path(p) as tmp:
                tmp.write_bytes(trimesh.exchange.ply.export_ply(tm, encoding="binary", vertex_normal=True))
            paths[name] = p
        d = model_diameter(V)
        lo, hi = V.min(0), V.max(0)
        infos[oid] = ModelInfo(oid, d, lo, hi - lo)
        objs[oid] = DemoObject(paths["models"], paths["gt"], out / "models", d)
    write_models_info(out / "models" / "models_info.json", infos)
    return objs
