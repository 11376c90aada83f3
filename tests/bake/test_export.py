import json

import numpy as np
import trimesh
from PIL import Image

from texpose.bake import BakeConfig, bake_texture, export_baked
from texpose.data.bop import read_models_info
from texpose.geometry.mesh import load_mesh, sample_texture

from .helpers import analytic_field, psnr


def _texture_of(tm: trimesh.Trimesh) -> np.ndarray:
    mat = tm.visual.material
    img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
    assert img is not None, "no texture wired to the material"
    return np.asarray(img.convert("RGB"))


def test_files_written(baked_sphere):
    res, out = baked_sphere
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["models_info.json", "obj_000003.glb", "obj_000003.mtl", "obj_000003.obj", "obj_000003.png",
                     "obj_000003.ply", "obj_000003_vc.ply"])
    assert "map_Kd obj_000003.png" in (out / "obj_000003.mtl").read_text()
    assert b"comment TextureFile obj_000003.png" in (out / "obj_000003.ply").read_bytes()[:400]
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_obj_glb_reload_in_trimesh(baked_sphere):
    res, out = baked_sphere
    tmesh = res.baked.textured
    for name in ("obj_000003.obj", "obj_000003.glb", "obj_000003.ply"):
        tm = trimesh.load(out / name, process=False, force="mesh")
        assert tm.visual.kind == "texture", name
        # same coordinates (mm, model frame) and same vertex order: no axis change
        np.testing.assert_allclose(tm.vertices, tmesh.vertices, atol=1e-4, err_msg=name)
        np.testing.assert_array_equal(tm.faces, tmesh.faces)
        np.testing.assert_allclose(tm.visual.uv, tmesh.uv, atol=1e-6, err_msg=name)
        tex = _texture_of(tm)
        np.testing.assert_array_equal(tex, tmesh.texture)
        # the texture seen through the reloaded file gives the field's colour at the vertices
        c = sample_texture(tex, np.asarray(tm.visual.uv))
        assert psnr(c, analytic_field(np.asarray(tm.vertices), None)) > 35.0, name
    glb = json.loads((out / "obj_000003.glb").read_bytes()[20:20 + int.from_bytes(
        (out / "obj_000003.glb").read_bytes()[12:16], "little")])
    pbr = glb["materials"][0]["pbrMetallicRoughness"]
    assert pbr["roughnessFactor"] == 1.0 and pbr["metallicFactor"] == 0.0 and "baseColorTexture" in pbr


def test_bop_ply_loads_with_uv_and_texture(baked_sphere):
    res, out = baked_sphere
    m = load_mesh(out / "obj_000003.ply")
    assert m.uv is not None and m.texture is not None
    np.testing.assert_allclose(m.vertices, res.baked.textured.vertices, atol=1e-4)
    np.testing.assert_allclose(m.vertex_normals, res.baked.textured.normals, atol=1e-5)
    np.testing.assert_array_equal(m.texture, np.asarray(Image.open(out / "obj_000003.png").convert("RGB")))


def test_vertex_colour_ply(baked_sphere):
    res, out = baked_sphere
    m = load_mesh(out / "obj_000003_vc.ply")
    assert m.vertex_colors is not None and m.uv is None
    assert len(m.vertices) == len(res.baked.clean.mesh.vertices)  # no seam duplicates
    assert psnr(m.vertex_colors, analytic_field(m.vertices, None)) > 33.0


def test_models_info_entry_merges(baked_sphere, sphere, tmp_path):
    res, out = baked_sphere
    info = read_models_info(out / "models_info.json")[3]
    np.testing.assert_allclose(info.diameter, 80.0, rtol=1e-3)
    np.testing.assert_allclose(info.min_xyz, sphere.vertices.min(0), atol=1e-6)
    np.testing.assert_allclose(info.size_xyz, np.ptp(sphere.vertices, axis=0), atol=1e-6)
    # a second object in the same folder keeps the first entry
    (tmp_path / "models_info.json").write_text((out / "models_info.json").read_text())
    b = bake_texture(sphere, analytic_field, BakeConfig(resolution=64, progress=False))
    files = export_baked(b, tmp_path, 7, formats=("ply", "models_info"))
    assert sorted(read_models_info(tmp_path / "models_info.json")) == [3, 7]
    assert [p.name for p in files["ply"]] == ["obj_000007.ply", "obj_000007.png"]
