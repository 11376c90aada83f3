import numpy as np
import pytest
import trimesh

from texpose.bake import MeshCleanError, clean_mesh
from texpose.geometry.mesh import Mesh


def test_merges_duplicates_and_drops_bad_faces():
    tm = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    V, F = np.asarray(tm.vertices), np.asarray(tm.faces)
    # a triangle soup (every face has its own corners) plus a degenerate and a repeated face
    soup_V = V[F].reshape(-1, 3)
    soup_F = np.arange(len(soup_V)).reshape(-1, 3)
    soup_F = np.vstack([soup_F, [[0, 0, 1]], soup_F[:1][:, [1, 2, 0]]])
    m = Mesh(soup_V, soup_F, np.zeros_like(soup_V), np.ones((len(soup_V), 3), np.float32))
    c = clean_mesh(m, sharp_angle_deg=None)
    assert len(c.mesh.vertices) == 8
    assert len(c.mesh.faces) == 12
    assert c.n_dropped_faces == 2
    np.testing.assert_array_equal(c.source_face, np.arange(12))
    # positions are kept and each cleaned vertex points to an input vertex at the same place
    np.testing.assert_allclose(c.mesh.vertices, soup_V[c.source_vertex])
    # corner order kept: a cleaned face has the same corner positions as its source face
    np.testing.assert_allclose(c.mesh.vertices[c.mesh.faces], soup_V[soup_F[c.source_face]])


def test_sharp_edges_split_keep_flat_normals(box):
    c = clean_mesh(box, sharp_angle_deg=60.0)
    assert len(c.mesh.vertices) == 24  # each box corner split into 3 (one per side)
    fn = c.mesh.face_normals
    for k in range(3):  # every corner's normal is its face's normal: shading stays flat
        np.testing.assert_allclose(c.mesh.vertex_normals[c.mesh.faces[:, k]], fn, atol=1e-9)
    smooth = clean_mesh(box, sharp_angle_deg=120.0)
    assert len(smooth.mesh.vertices) == 8


def test_smooth_sphere_not_split(sphere):
    c = clean_mesh(sphere)
    assert len(c.mesh.vertices) == len(sphere.vertices) and c.n_split == 0
    assert (np.einsum("ij,ij->i", c.mesh.vertex_normals, sphere.vertex_normals[c.source_vertex]) > 0.99).all()


def test_all_degenerate_raises():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]) * 10
    with pytest.raises(MeshCleanError, match="degenerate"):
        clean_mesh(Mesh(V, np.array([[0, 1, 2]]), np.zeros((3, 3))))
