import numpy as np
import pytest
import trimesh
from PIL import Image

from texpose.geometry import (MeshError, MeshRaycaster, load_mesh, make_K, make_T, model_diameter, raycast_scene)
from texpose.geometry.mesh import sample_texture

K = make_K(500.0, 500.0, 63.5, 47.5)


def _write_textured_ply(path, binary=False):
    """A quad (two triangles) in mm with texture_u/v and a 2x2 texture: BOP's textured PLY."""
    V = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], float)
    UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    tex = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 0]]], np.uint8)  # row 0 = top (v=1)
    Image.fromarray(tex).save(path.parent / "tex.png")
    lines = ["ply", "format ascii 1.0", "comment TextureFile tex.png", "element vertex 4",
             "property float x", "property float y", "property float z",
             "property float texture_u", "property float texture_v",
             "element face 2", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{v[0]} {v[1]} {v[2]} {uv[0]} {uv[1]}" for v, uv in zip(V, UV)]
    lines += [f"3 {f[0]} {f[1]} {f[2]}" for f in F]
    path.write_text("\n".join(lines) + "\n")
    return V, tex


def test_load_lmo_ascii_ply_with_colours_and_normals(lmo):
    m = load_mesh(lmo.model_path(9))
    assert m.vertices.shape == (7912, 3) and m.faces.shape == (15820, 3)
    assert m.vertex_colors is not None and m.vertex_colors.max() <= 1.0
    assert abs(np.linalg.norm(m.vertex_normals, axis=1) - 1).max() < 1e-4
    assert abs(m.diameter - lmo.models_info[9].diameter) < 0.01 * lmo.models_info[9].diameter
    assert np.allclose(m.bbox_min, lmo.models_info[9].min_xyz, atol=0.05)
    nocs = m.nocs(m.vertices)
    assert nocs.min() >= 0 and nocs.max() <= 1


def test_binary_ply_same_as_ascii(lmo, tmp_path):
    m = load_mesh(lmo.model_path(1))
    tm = trimesh.Trimesh(m.vertices, m.faces, vertex_colors=(m.vertex_colors * 255).astype(np.uint8), process=False)
    p = tmp_path / "bin.ply"
    p.write_bytes(trimesh.exchange.ply.export_ply(tm, encoding="binary"))
    assert p.read_bytes()[:40].find(b"binary_little_endian") > 0
    b = load_mesh(p)
    assert np.allclose(b.vertices, m.vertices, atol=1e-4) and np.array_equal(b.faces, m.faces)
    assert np.allclose(b.vertex_colors, m.vertex_colors, atol=1 / 255)


def test_textured_bop_ply_uv_convention(tmp_path):
    _write_textured_ply(tmp_path / "obj.ply")
    m = load_mesh(tmp_path / "obj.ply")
    assert m.uv is not None and m.texture is not None and m.texture.shape == (2, 2, 3)
    # texel row 0 is v = 1 (top): uv (0.25, 0.75) is the top-left texel, red
    assert np.allclose(sample_texture(m.texture, np.array([[0.25, 0.75]])), [[1, 0, 0]])
    assert np.allclose(sample_texture(m.texture, np.array([[0.25, 0.25]])), [[0, 0, 1]])


def test_obj_and_glb_with_texture(tmp_path):
    box = trimesh.creation.box((80, 60, 40))
    uv = (box.vertices[:, :2] - box.vertices[:, :2].min(0)) / np.ptp(box.vertices[:, :2], 0)
    img = Image.fromarray(np.random.default_rng(0).integers(0, 255, (16, 16, 3), dtype=np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    for ext in ("obj", "glb"):
        p = tmp_path / f"box.{ext}"
        box.export(p)
        m = load_mesh(p)
        assert m.uv is not None and m.texture is not None, ext
        assert np.allclose(np.sort(m.vertices, 0)[[0, -1]], np.sort(box.vertices, 0)[[0, -1]], atol=1e-4), ext


def test_metres_and_missing_rejected(tmp_path):
    p = tmp_path / "m.ply"
    trimesh.creation.box((0.1, 0.1, 0.1)).export(p)
    with pytest.raises(MeshError, match="metres"):
        load_mesh(p)
    m = load_mesh(p, units="m")
    assert abs(m.extent.max() - 100.0) < 1e-4  # PLY stores float32
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "nope.ply")
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\ngarbage\n")
    with pytest.raises(MeshError, match="bad.ply"):
        load_mesh(tmp_path / "bad.ply")


def test_diameter_exact():
    box = trimesh.creation.box((30, 40, 120))
    assert abs(model_diameter(box.vertices) - 130.0) < 1e-9


def test_raycast_sphere_analytic(tmp_path):
    r, dist = 50.0, 400.0
    sph = trimesh.creation.icosphere(5, radius=r)
    p = tmp_path / "s.ply"
    sph.export(p)
    m = load_mesh(p)
    gb = MeshRaycaster(m).render(make_T(np.eye(3), [0, 0, dist]), K, 96, 128)
    # analytic silhouette: pixels whose ray passes within r of the centre
    u, v = np.meshgrid(np.arange(128), np.arange(96))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    cz = dn[..., 2] * dist
    miss2 = dist ** 2 - cz ** 2
    inside = miss2 < (r * 0.995) ** 2  # facets sit inside the true sphere
    assert gb.hit[inside].all()
    assert not gb.hit[miss2 > r ** 2].any()
    # depth along z of the analytic sphere, within the tessellation error
    tt = cz - np.sqrt(np.maximum(r ** 2 - miss2, 0))
    z = tt * dn[..., 2]
    assert np.abs(gb.depth[inside] - z[inside]).max() < 0.5
    # normals point back to the camera and xyz lies on the sphere
    assert (gb.normal_c[gb.hit][:, 2] < 0.2).all()
    assert np.abs(np.linalg.norm(gb.xyz_m[gb.hit], axis=1) - r).max() < 0.2
    assert np.allclose(gb.bary[gb.hit].sum(1), 1, atol=1e-6)


def test_raycast_out_of_view_and_behind(tmp_path):
    p = tmp_path / "b.ply"
    trimesh.creation.box((20, 20, 20)).export(p)
    rc = MeshRaycaster(load_mesh(p))
    assert not rc.render(make_T(np.eye(3), [5000, 0, 500]), K, 96, 128).hit.any()
    assert not rc.render(make_T(np.eye(3), [0, 0, -500]), K, 96, 128).hit.any()


def test_zbuffer_two_objects(tmp_path):
    p = tmp_path / "b.ply"
    trimesh.creation.box((40, 40, 40)).export(p)
    rc = MeshRaycaster(load_mesh(p))
    near, far = make_T(np.eye(3), [10, 0, 300]), make_T(np.eye(3), [0, 0, 500])
    sc = raycast_scene([rc, rc], [far, near], K, 96, 128)
    assert (sc.masks_visib[1] == sc.masks[1]).all()             # the near box is fully visible
    assert (sc.masks_visib[0] & sc.masks[1]).sum() == 0          # the far one is hidden behind it
    assert sc.masks_visib[0].sum() < sc.masks[0].sum()
    assert set(np.unique(sc.inst)) == {-1, 0, 1}
    assert np.allclose(sc.depth[sc.masks[1]], 280.0)


def test_colors_from_texture_in_raycast(tmp_path):
    """Each corner of the image shows its own texel: a flip of u, of v or both (a 180 deg turn)
    would swap at least two of the four distinct colours."""
    _, tex = _write_textured_ply(tmp_path / "q.ply")
    m = load_mesh(tmp_path / "q.ply")
    # looking at the quad's front (+z normal faces the camera: rotate 180 deg about x)
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0, 0, 300])
    gb = MeshRaycaster(m).render(T, K, 96, 128)
    assert gb.hit.all()  # the quad fills the image
    # model +y (texture top, v=1) is image up after the flip; model -x is image left
    corners = {"top left": (slice(0, 8), slice(0, 8)), "top right": (slice(0, 8), slice(-8, None)),
               "bottom left": (slice(-8, None), slice(0, 8)), "bottom right": (slice(-8, None), slice(-8, None))}
    texel = {"top left": tex[0, 0], "top right": tex[0, 1], "bottom left": tex[1, 0], "bottom right": tex[1, 1]}
    for name, (rows, cols) in corners.items():
        got = np.median(gb.color[rows, cols].reshape(-1, 3), 0)
        np.testing.assert_allclose(got, texel[name] / 255.0, atol=0.15, err_msg=name)
