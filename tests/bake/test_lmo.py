"""Real data: bake the LM-O duck (scanned mesh, vertex colours) with coverage from
a few annotated training views."""
import numpy as np
import pytest

from texpose.bake import BakeConfig, TrainingView, bake_texture
from texpose.data.bop import BopDataset
from texpose.geometry.mesh import load_mesh

from .helpers import LMO, analytic_field, psnr, surface_samples


@pytest.fixture(scope="module")
def duck_views():
    ds = BopDataset(LMO)
    scene = ds.scene(2)
    views = []
    for im_id in scene.image_ids[:40:8]:
        for g in scene.gt[im_id]:
            if g.obj_id == 9:
                cam = scene.camera(im_id)
                views.append(TrainingView(g.T_m2c, cam.cam_K, 480, 640))
    assert len(views) >= 3
    return load_mesh(ds.model_path(9)), views


def test_duck_bake_coverage_and_cad_fallback(duck_views):
    mesh, views = duck_views
    b = bake_texture(mesh, analytic_field, BakeConfig(resolution=256, progress=False), views=views)
    assert b.atlas.attempts >= 1 and b.atlas.size == 256
    seen = b.stats["seen_fraction"]
    assert 0.2 < seen < 0.95  # a handful of views from one side of the scene
    m = b.textured.to_mesh()
    pts, fi, bary = surface_samples(m, 4000)
    got = m.colors_at(fi, bary)
    # texel by texel: seen texels carry the field, unseen ones the scan's vertex colours
    uv = np.einsum("nk,nkc->nc", bary, m.uv[m.faces[fi]])
    i = np.clip(((1 - uv[:, 1]) * 256).astype(int), 0, 255)
    j = np.clip((uv[:, 0] * 256).astype(int), 0, 255)
    frac = b.seen_fraction[i, j]
    # atlas face k is cleaned face k; its corners keep the order of input face source_face[k]
    cad_col = mesh.colors_at(b.clean.source_face[fi], bary)
    np.testing.assert_allclose(mesh.vertices[mesh.faces[b.clean.source_face[fi]]], m.vertices[m.faces[fi]],
                               atol=1e-4)
    inner_seen, inner_unseen = frac == 1.0, frac == 0.0
    assert inner_seen.sum() > 200 and inner_unseen.sum() > 200
    assert psnr(got[inner_seen], analytic_field(pts[inner_seen], None)) > 28.0
    assert psnr(got[inner_unseen], cad_col[inner_unseen]) > 22.0
