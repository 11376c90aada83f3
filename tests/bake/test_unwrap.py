import numpy as np
import pytest
import trimesh

from texpose.bake import UnwrapConfig, UnwrapError, clean_mesh, rasterise_uv, unwrap
from texpose.geometry.mesh import Mesh


def test_one_page_uvs_in_range_charts_disjoint(sphere):
    mesh = clean_mesh(sphere).mesh
    atlas = unwrap(mesh, UnwrapConfig(resolution=128, padding=2))
    assert atlas.size == 128 and atlas.attempts == 1
    np.testing.assert_allclose(atlas.vertices, mesh.vertices[atlas.vmapping])  # V[vmapping]
    np.testing.assert_array_equal(atlas.vmapping[atlas.faces], mesh.faces)  # same faces and corners
    assert atlas.uv.min() >= 0.0 and atlas.uv.max() <= 1.0
    # no texel is claimed by two faces with different surface points: charts do not overlap
    px = atlas.uv_pixels(512)
    face_a, _ = rasterise_uv(px, atlas.faces, 512)
    face_b, _ = rasterise_uv(px, atlas.faces[::-1], 512)  # reverse order: "later wins" flips
    both = (face_a >= 0) & (face_b >= 0)
    fb = len(atlas.faces) - 1 - face_b[both]
    same_or_adjacent = np.array([len(set(atlas.faces[a]) & set(atlas.faces[b])) >= 2 or a == b
                                 for a, b in zip(face_a[both], fb)])
    assert same_or_adjacent.mean() == 1.0


def test_crash_in_child_is_retried(sphere, caplog):
    mesh = clean_mesh(sphere).mesh
    atlas = unwrap(mesh, UnwrapConfig(resolution=64, padding=2, crash_attempts=1))
    assert atlas.attempts == 2
    assert "signal 11" in atlas.stats["errors"][0]
    assert "retrying" in caplog.text


def test_every_attempt_crashing_raises(sphere):
    mesh = clean_mesh(sphere).mesh
    with pytest.raises(UnwrapError, match="failed 2 times"):
        unwrap(mesh, UnwrapConfig(resolution=64, attempts=2, crash_attempts=2))


def test_cache_reuses_atlas(sphere, tmp_path):
    mesh = clean_mesh(sphere).mesh
    cfg = UnwrapConfig(resolution=64, padding=2, cache_dir=tmp_path)
    a = unwrap(mesh, cfg)
    b = unwrap(mesh, cfg)
    assert b.stats.get("cached") and not a.stats.get("cached")
    np.testing.assert_array_equal(a.uv, b.uv)


def test_real_xatlas_segfault_is_survived_and_retried():
    """xatlas 0.0.11 segfaults on this 82k-face icosphere (seen on this project's machines: every
    time, with or without normals or bounded charts); a retry with a 1e-4 jitter passes."""
    tm = trimesh.creation.icosphere(subdivisions=6, radius=50.0)
    mesh = Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), np.asarray(tm.vertex_normals))
    atlas = unwrap(mesh, UnwrapConfig(resolution=128, padding=1))
    assert atlas.attempts >= 2 and "signal 11" in atlas.stats["errors"][0], \
        "xatlas no longer crashes on this mesh: the crash path is then covered by test_crash_in_child_is_retried only"
    np.testing.assert_array_equal(atlas.vmapping[atlas.faces], mesh.faces)
    assert 0.0 <= atlas.uv.min() and atlas.uv.max() <= 1.0
