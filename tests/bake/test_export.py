import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from texpose.bake import BakeConfig, bake_texture, export_baked
from texpose.data.bop import read_models_info
from texpose.geometry.conventions import T_GLTF_FROM_BOP
from texpose.geometry.mesh import MeshError, load_mesh, sample_texture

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
                            "obj_000003.ply", "obj_000003.usda", "obj_000003.usdz", "obj_000003_vc.ply"])
    assert "map_Kd obj_000003.png" in (out / "obj_000003.mtl").read_text()
    assert b"comment TextureFile obj_000003.png" in (out / "obj_000003.ply").read_bytes()[:400]
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_obj_glb_reload_in_trimesh(baked_sphere):
    res, out = baked_sphere
    tmesh = res.baked.textured
    for name in ("obj_000003.obj", "obj_000003.glb", "obj_000003.ply"):
        tm = trimesh.load(out / name, process=False, force="mesh")
        assert tm.visual.kind == "texture", name
        # same coordinates (mm, model frame) and same vertex order; the GLB by glTF's conventions: metres,
        # BOP's +z up as glTF's +Y up (a viewer shows it at its real size, upright)
        v = tm.vertices
        if name.endswith(".glb"):
            v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1) * 1000.0
        np.testing.assert_allclose(v, tmesh.vertices, atol=1e-4, err_msg=name)
        np.testing.assert_array_equal(tm.faces, tmesh.faces)
        np.testing.assert_allclose(tm.visual.uv, tmesh.uv, atol=1e-6, err_msg=name)
        tex = _texture_of(tm)
        np.testing.assert_array_equal(tex, tmesh.texture)
        # the texture seen through the reloaded file gives the field's colour at the vertices
        c = sample_texture(tex, np.asarray(tm.visual.uv))
        assert psnr(c, analytic_field(v, None)) > 35.0, name
    glb = json.loads((out / "obj_000003.glb").read_bytes()[20:20 + int.from_bytes(
        (out / "obj_000003.glb").read_bytes()[12:16], "little")])
    pbr = glb["materials"][0]["pbrMetallicRoughness"]
    assert pbr["roughnessFactor"] == 1.0 and pbr["metallicFactor"] == 0.0 and "baseColorTexture" in pbr
    rec = glb["asset"]["extras"]["texpose"]
    assert (rec["frame"], rec["source_unit"], rec["obj_id"]) == ("gltf", "mm", 3)
    node = [n for n in glb["nodes"] if "mesh" in n][0]
    np.testing.assert_allclose(np.asarray(node["matrix"]).reshape(4, 4).T, T_GLTF_FROM_BOP)  # column-major


def test_glb_round_trip_through_texpose(baked_sphere, tmp_path):
    """texpose reads its own GLBs back in BOP mm (whatever the frame), so a render at a BOP pose matches the
    PLY's; a GLB with a broken texpose record is refused by name."""
    from texpose.bake.export import export_glb
    from texpose.geometry.conventions import make_T
    from texpose.geometry.raycast import MeshRaycaster

    res, out = baked_sphere
    ply = load_mesh(out / "obj_000003.ply")
    T = make_T(np.eye(3), [3.0, -2.0, 300.0])
    K = np.array([[500.0, 0, 63.5], [0, 500.0, 63.5], [0, 0, 1]])
    want = MeshRaycaster(ply).render(T, K, 128, 128)
    for path in (out / "obj_000003.glb", export_glb(res.baked.textured, tmp_path / "bop.glb", frame="bop")):
        m = load_mesh(path)
        np.testing.assert_allclose(m.vertices, ply.vertices, atol=1e-4)
        np.testing.assert_allclose(m.vertex_normals, ply.vertex_normals, atol=1e-4)
        got = MeshRaycaster(m).render(T, K, 128, 128)
        assert np.array_equal(got.hit, want.hit)
        assert psnr(got.color[want.hit], want.color[want.hit]) > 45.0
    export_glb(res.baked.textured, tmp_path / "broken.glb", extras={"node_from_source": np.zeros((4, 4)).tolist()})
    with pytest.raises(MeshError, match=r"broken\.glb: asset\.extras\.texpose\.node_from_source is not an invertible"):
        load_mesh(tmp_path / "broken.glb")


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


def test_usd_reads_back_with_pxr(baked_sphere):
    """The USD layer and package: mm points with metersPerUnit 0.001 and upAxis Z, triangles, normals and
    st as ours, a UsdPreviewSurface whose diffuse colour is a UsdUVTexture of the PNG (packaged in the usdz)."""
    import zipfile

    from pxr import Usd, UsdGeom, UsdShade

    res, out = baked_sphere
    tm = res.baked.textured
    for name in ("obj_000003.usda", "obj_000003.usdz"):
        stage = Usd.Stage.Open(str(out / name))
        assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001 and UsdGeom.GetStageUpAxis(stage) == "Z", name
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/obj_000003/mesh"))
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get()), tm.vertices, atol=1e-4)
        assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get())) == {3}
        np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), tm.faces)
        np.testing.assert_allclose(np.asarray(mesh.GetNormalsAttr().Get()), tm.normals, atol=1e-6)
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        assert st.GetInterpolation() == "vertex"
        np.testing.assert_allclose(np.asarray(st.Get()), tm.uv, atol=1e-6)
        mat = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
        surf = mat.ComputeSurfaceSource()[0]
        assert surf.GetIdAttr().Get() == "UsdPreviewSurface" and surf.GetInput("roughness").Get() == 1.0
        tex = surf.GetInput("diffuseColor").GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(tex.GetPrim())
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        assert tex.GetInput("file").Get().path == "./obj_000003.png"
    with zipfile.ZipFile(out / "obj_000003.usdz") as z:
        assert sorted(z.namelist()) == ["obj_000003.png", "obj_000003.usda"]
        assert z.read("obj_000003.png") == (out / "obj_000003.png").read_bytes()
