"""Helpers of the bake tests: an analytic radiance field, PSNR, generated meshes."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from texpose.geometry.mesh import Mesh

LMO = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "lmo"


def analytic_field(points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
    """Smooth, non-symmetric colour = f(xyz) in [0.15, 0.85] (a flipped or shifted
    UV lookup gives a different colour)."""
    p = np.asarray(points_m, np.float64)
    return 0.5 + 0.35 * np.sin(p[:, [0, 1, 2]] / np.array([11.0, 13.0, 17.0]) + p[:, [1, 2, 0]] / 29.0
                               + np.array([0.0, 1.0, 2.0]))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10.0 * np.log10(1.0 / max(float(np.mean((np.asarray(a) - np.asarray(b)) ** 2)), 1e-12)))


def to_mesh(tm: trimesh.Trimesh, color=(0.3, 0.3, 0.3)) -> Mesh:
    V = np.asarray(tm.vertices, np.float64)
    return Mesh(V, np.asarray(tm.faces, np.int64), np.asarray(tm.vertex_normals, np.float64),
                np.tile(np.asarray(color, np.float32), (len(V), 1)))


def surface_samples(mesh: Mesh, n: int, seed: int = 0):
    """n random surface points: (points (n, 3), face (n,), bary (n, 3))."""
    pts, fi = trimesh.sample.sample_surface(mesh.trimesh, n, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(mesh.vertices[mesh.faces[fi]], pts)
    return np.asarray(pts), np.asarray(fi), np.clip(bary, 0, 1)
