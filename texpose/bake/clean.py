"""Mesh cleaning before unwrapping: weld duplicate vertices, drop degenerate and
duplicate faces, split vertices along sharp edges so normals stay crisp.

Corner order within each face is kept, so barycentrics on a cleaned face are
valid on its source face (``source_face``) too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..geometry.mesh import Mesh


class MeshCleanError(ValueError):
    """Nothing usable is left of a mesh after cleaning."""


@dataclass
class CleanMesh:
    """A cleaned mesh with its links to the input.

    mesh: the cleaned Mesh (mm); source_vertex (V',) index of an input vertex at
    the same position; source_face (F',) index of the input face each face came from.
    """

    mesh: Mesh
    source_vertex: np.ndarray
    source_face: np.ndarray
    n_merged: int
    n_dropped_faces: int
    n_split: int


def clean_mesh(mesh: Mesh, merge_tol_mm: float = 1e-5, sharp_angle_deg: float | None = 60.0,
               min_area_mm2: float = 1e-12) -> CleanMesh:
    """Weld vertices closer than ``merge_tol_mm`` (grid quantisation), drop faces
    with repeated corners, zero area or the same vertex set as an earlier face,
    then split vertices whose incident faces meet at more than ``sharp_angle_deg``
    (None: no split). Vertex normals are recomputed (area weighted) after the split.
    """
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    if len(F) == 0:
        raise MeshCleanError(f"{mesh.path or 'mesh'}: no faces")
    # --- weld: quantise to the tolerance grid (trimesh.grouping.unique_rows does the same job)
    q = np.round(V / merge_tol_mm).astype(np.int64)
    _, first, inv = np.unique(q, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    V1 = V[first]
    F1 = inv[F]
    src_v = first
    # --- degenerate and duplicate faces
    ok = (F1[:, 0] != F1[:, 1]) & (F1[:, 1] != F1[:, 2]) & (F1[:, 0] != F1[:, 2])
    area = trimesh.triangles.area(V1[F1])
    ok &= area > min_area_mm2
    keep = np.flatnonzero(ok)
    _, uniq = np.unique(np.sort(F1[keep], axis=1), axis=0, return_index=True)
    keep = keep[np.sort(uniq)]
    F1 = F1[keep]
    if len(F1) == 0:
        raise MeshCleanError(f"{mesh.path or 'mesh'}: every face is degenerate")
    # drop vertices no face uses
    used, F1 = np.unique(F1, return_inverse=True)
    F1 = F1.reshape(-1, 3)
    V1, src_v = V1[used], src_v[used]
    n_before = len(V1)
    if sharp_angle_deg is not None:
        V1, F1, src_local = split_sharp_edges(V1, F1, sharp_angle_deg)
        src_v = src_v[src_local]
    normals = area_weighted_normals(V1, F1)
    vcol = None if mesh.vertex_colors is None else np.asarray(mesh.vertex_colors)[src_v]
    out = Mesh(V1, F1, normals, vcol, None, None, mesh.path)
    return CleanMesh(out, src_v, keep, n_merged=len(V) - len(first), n_dropped_faces=len(F) - len(keep),
                     n_split=len(V1) - n_before)


def area_weighted_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(V, 3) unit vertex normals, the area-weighted mean of incident face normals."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # length = 2 x area
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 0, n / np.maximum(ln, 1e-300), np.array([0.0, 0.0, 1.0]))


def split_sharp_edges(V: np.ndarray, F: np.ndarray, angle_deg: float):
    """Duplicate vertices across edges sharper than ``angle_deg``.

    Corners (face, k) that share a vertex are joined through the smooth edges
    around it; each connected group of corners becomes one output vertex.
    Returns (V', F', source (V',) index into V).
    """
    tm = trimesh.Trimesh(V, F, process=False)
    adj = np.asarray(tm.face_adjacency)
    if len(adj) == 0:
        return V, F, np.arange(len(V))
    smooth = np.asarray(tm.face_adjacency_angles) <= np.radians(angle_deg)
    adj, edges = adj[smooth], np.asarray(tm.face_adjacency_edges)[smooth]
    nC = 3 * len(F)
    rows, cols = [], []
    for e in range(2):
        vtx = edges[:, e]
        ca = adj[:, 0] * 3 + np.argmax(F[adj[:, 0]] == vtx[:, None], axis=1)
        cb = adj[:, 1] * 3 + np.argmax(F[adj[:, 1]] == vtx[:, None], axis=1)
        rows.append(ca)
        cols.append(cb)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nC, nC))
    _, label = connected_components(g, directed=False)
    corner_vertex = F.reshape(-1)
    # a group never spans two input vertices (joins are vertex-to-same-vertex)
    _, first, new_index = np.unique(label, return_index=True, return_inverse=True)
    src = corner_vertex[first]
    return V[src], new_index.reshape(-1, 3), src
