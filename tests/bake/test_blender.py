"""The exported OBJ and GLB import in Blender (bpy, run in a child process) with
unchanged coordinates and the baked PNG wired to the material."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from texpose.geometry.mesh import sample_texture

from .helpers import analytic_field, psnr

REPO = Path(__file__).resolve().parents[2]


def _blender_view(kind: str, path: Path, tmp_path: Path) -> dict:
    out = tmp_path / f"{kind}.npz"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "texpose.render.blender.import_check", kind, str(path), str(out)],
                          capture_output=True, text=True, timeout=120, env=env, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with np.load(out) as d:
        return {k: d[k] for k in d.files}


@pytest.mark.blender
@pytest.mark.parametrize("kind", ["obj", "glb", "glb_bop", "usda", "usdz"])
def test_blender_import(baked_sphere, tmp_path, kind):
    from texpose.bake.export import export_glb

    res, out = baked_sphere
    tm = res.baked.textured
    path = out / f"obj_000003.{kind}"
    if kind == "glb_bop":  # --glb-frame bop: mm in the BOP axes
        path = export_glb(tm, tmp_path / "obj_000003_bop.glb", frame="bop")
    d = _blender_view(kind[:3], path, tmp_path)
    xyz = d["loop_xyz"]
    if kind in ("glb", "usda", "usdz"):
        # glTF by the spec: Blender shows metres, and its Y-up -> Z-up import undoes our +z -> +Y node, so
        # the object stands upright at the BOP coordinates / 1000
        xyz = xyz * 1000.0
    elif kind == "glb_bop":  # the importer turns Y-up into Blender's Z-up: (x, y, z) -> (x, -z, y)
        xyz = np.stack([xyz[:, 0], xyz[:, 2], -xyz[:, 1]], 1)
    # every face corner Blender has is one of our vertices, position and uv both (seam
    # copies share a position and differ in uv), and every vertex is used
    key = 1000.0  # uv units -> mm for the joint search
    dist, nn = cKDTree(np.hstack([tm.vertices, tm.uv * key])).query(np.hstack([xyz, d["loop_uv"] * key]))
    assert dist.max() < 1e-2
    assert len(np.unique(nn)) == len(tm.vertices)
    np.testing.assert_allclose(xyz, tm.vertices[nn], atol=1e-3)
    if kind in ("glb", "usda", "usdz"):  # the real size in metres
        ext = d["loop_xyz"].max(0) - d["loop_xyz"].min(0)
        np.testing.assert_allclose(ext, (tm.vertices.max(0) - tm.vertices.min(0)) / 1000.0, atol=1e-6)
    np.testing.assert_allclose(d["loop_uv"], tm.uv[nn], atol=1e-5)
    # the image node holds our texture; Blender stores row 0 at the bottom
    img = (np.asarray(d["image"])[::-1, :, :3] * 255).round().astype(np.uint8)
    assert img.shape == tm.texture.shape
    assert np.abs(img.astype(int) - tm.texture).max() <= 1
    if kind in ("obj", "usda"):
        assert Path(str(d["image_name"])).name == "obj_000003.png"
    assert bool(d["linked"]) and float(d["roughness"]) == 1.0 and float(d["metallic"]) == 0.0
    # what Blender would shade at each corner is the field's colour there
    assert psnr(sample_texture(img, d["loop_uv"]), analytic_field(xyz, None)) > 35.0


@pytest.mark.blender
@pytest.mark.parametrize("ext", ["obj", "glb", "usdz"])
def test_blender_render_matches_field(baked_sphere, tmp_path, ext):
    """The issue's quality bar: the baked OBJ rendered by Blender (Cycles, texture as
    emission, one ray per pixel centre) at a pose matches the field at the same
    surface points: PSNR >= 30 dB inside the object, silhouette where ray casting has it."""
    import cv2

    from texpose.geometry.conventions import make_T
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.geometry.rotations import random_rotations

    res, out = baked_sphere
    R = random_rotations(np.random.default_rng(3), 1)[0]
    T = make_T(R, [6.0, -4.0, 260.0])
    K = np.array([[400.0, 0, 81.3], [0, 403.0, 58.7], [0, 0, 1]])
    H, W = 120, 160
    np.savez(tmp_path / "pose.npz", T_m2c=T, cam_K=K, height=H, width=W)
    png = tmp_path / "render.png"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "texpose.render.blender.emission_render", str(out / f"obj_000003.{ext}"),
                           str(tmp_path / "pose.npz"), str(png)], capture_output=True, text=True, timeout=180, env=env,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    img = cv2.cvtColor(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
    gb = MeshRaycaster(res.baked.textured.to_mesh()).render(T, K, H, W)
    alpha = img[..., 3] > 250
    assert (alpha & gb.hit).sum() / (alpha | gb.hit).sum() > 0.99  # same silhouette: camera conventions agree
    inner = cv2.erode(gb.hit.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & alpha
    assert inner.sum() > 2000
    assert psnr(img[..., :3][inner] / 255.0, analytic_field(gb.xyz_m[inner], None)) >= 30.0
