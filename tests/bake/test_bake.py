import numpy as np
import pytest

from texpose.bake import BakeConfig, BakeError, TrainingView, bake_texture, coverage_from_views, resolution_from_views
from texpose.geometry.conventions import make_T
from texpose.geometry.mesh import load_mesh, sample_texture

from .helpers import analytic_field, psnr, surface_samples

CFG = BakeConfig(resolution=256, progress=False)


def test_uv_convention_roundtrip_through_png(baked_sphere):
    """Baked, saved as PNG + BOP PLY, loaded and sampled at the surface: the field's colour."""
    res, out = baked_sphere
    mesh = load_mesh(out / "obj_000003.ply")
    assert mesh.uv is not None and mesh.texture is not None and mesh.texture.shape == (256, 256, 3)
    pts, fi, bary = surface_samples(mesh, 20000)
    got = mesh.colors_at(fi, bary)
    assert psnr(got, analytic_field(pts, None)) > 38.0
    # the test can fail: reading the PNG with row 0 as v = 0 (xatlas' convention) is wrong
    uv = np.einsum("nk,nkc->nc", bary, mesh.uv[mesh.faces[fi]])
    flipped = sample_texture(mesh.texture, np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1))
    assert psnr(flipped, analytic_field(pts, None)) < 20.0


def test_seams_and_gutters_filled(baked_sphere):
    res, _ = baked_sphere
    tex = res.baked.textured.texture.astype(np.float32) / 255
    # field range is [0.15, 0.85]: no black (unfilled) texel anywhere, gutters included
    assert tex.min() >= 0.15 - 2 / 255 and tex.max() <= 0.85 + 2 / 255
    # bilinear lookups at the chart borders (every atlas vertex lies on one or inside) stay right
    tm = res.baked.textured
    assert psnr(tm.vertex_colors(), analytic_field(tm.vertices, None)) > 35.0
    assert 0.3 < res.baked.chart_mask.mean() < 0.9


def _top_view(height=240, width=320):
    # camera 400 mm above +z looking down (OpenCV: x right, y down, z forward); 1 mm per pixel
    R = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    K = np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]])
    return TrainingView(make_T(R, [0, 0, 400.0]), K, height, width)


def green(p, n):
    return np.tile([0.0, 1.0, 0.0], (len(p), 1))


@pytest.mark.parametrize("kind", ["views", "callback", "vertex_array"])
def test_unseen_texels_get_cad_colour(sphere, kind):
    # CAD colour of the fixture: grey 0.3; the field says green
    cov = {"views": [_top_view()],
           "callback": lambda p, n: p[:, 2] > 0,
           "vertex_array": sphere.vertices[:, 2] > 0}[kind]
    b = bake_texture(sphere, green, CFG, coverage=cov)
    m = b.textured.to_mesh()
    pts, fi, bary = surface_samples(m, 5000, seed=1)
    c = m.colors_at(fi, bary)
    # (points within a pixel of the silhouette may count as unseen)
    top, bottom = pts[:, 2] > 20, pts[:, 2] < -12
    np.testing.assert_allclose(c[top], np.tile([0, 1, 0], (top.sum(), 1)), atol=0.02)
    np.testing.assert_allclose(c[bottom], 0.3, atol=0.02)
    assert 0.35 < b.stats["seen_fraction"] < 0.65


def test_unseen_nearest_mode_never_cad(sphere):
    cfg = BakeConfig(resolution=128, progress=False, unseen="nearest")
    b = bake_texture(sphere, green, cfg, coverage=lambda p, n: p[:, 2] > 0)
    np.testing.assert_allclose(b.textured.vertex_colors(), np.tile([0, 1, 0], (len(b.textured.vertices), 1)),
                               atol=0.02)


def test_view_coverage_is_the_visible_hemisphere(sphere):
    cov = coverage_from_views(sphere, [_top_view()])
    pts, fi, bary = surface_samples(sphere, 4000, seed=2)
    n = sphere.normals_at(fi, bary)
    seen = cov(pts, n)
    # the camera at z = 400 sees the cap above z = r^2 / 400 = 4 mm; pixels near the
    # silhouette (and grazing cos < 0.1) may miss
    assert seen[pts[:, 2] > 20].all() and not seen[pts[:, 2] < 3].any()
    # an occluder mask hides the half x < 0 of the image
    v = _top_view()
    v.mask = np.zeros((v.height, v.width), bool)
    v.mask[:, 160:] = True
    seen2 = coverage_from_views(sphere, [v])(pts, n)
    assert not seen2[pts[:, 0] < -2].any() and seen2[(pts[:, 0] > 2) & (pts[:, 2] > 20)].all()


def test_resolution_from_views(sphere):
    v = _top_view()  # footprint 400 / 400 = 1 mm per pixel -> 1 texel per mm
    area = float(sphere.trimesh.area)
    expect = np.sqrt(area * 1.0 / 0.65)
    assert resolution_from_views(sphere, [v], oversample=1.0, min_res=16, multiple=16) == int(np.ceil(expect / 16) * 16)
    assert resolution_from_views(sphere, [v], oversample=2.0, min_res=16, multiple=16) == \
        int(np.ceil(2 * expect / 16) * 16)
    assert resolution_from_views(sphere, [v]) == 384  # 2 x 176 rounded up to 128
    # the default BakeConfig takes it from the views
    b = bake_texture(sphere, green, BakeConfig(texel_oversample=1.0, progress=False), views=[v])
    assert b.atlas.size == 256  # 176 clipped to min_res


def test_bad_field_output_raises(sphere):
    with pytest.raises(BakeError, match="shape"):
        bake_texture(sphere, lambda p, n: np.zeros((len(p), 4)), BakeConfig(resolution=64, progress=False))
    with pytest.raises(BakeError, match="NaN"):
        bake_texture(sphere, lambda p, n: np.full((len(p), 3), np.nan), BakeConfig(resolution=64, progress=False))
    with pytest.raises(BakeError, match="vertices"):
        bake_texture(sphere, green, BakeConfig(resolution=64, progress=False), coverage=np.ones(5, bool))


def test_edges_supersampling_same_texture_fewer_queries(sphere, baked_sphere):
    full, _ = baked_sphere
    b = bake_texture(sphere, analytic_field, BakeConfig(resolution=256, supersample_mode="edges", progress=False))
    assert b.stats["queried_points"] < 0.5 * full.stats["queried_points"]
    m = b.textured.to_mesh()
    pts, fi, bary = surface_samples(m, 20000)
    assert psnr(m.colors_at(fi, bary), analytic_field(pts, None)) > 38.0
    diff = np.abs(b.textured.texture.astype(int) - full.baked.textured.texture.astype(int))
    assert np.percentile(diff, 99) <= 2


def test_view_query_adapters(sphere):
    from texpose.bake import NormalViewQuery, ViewAveragedQuery
    from texpose.geometry.conventions import invert_T

    def fn(p, d):  # view dependent: colour = 0.5 + 0.4 * direction
        return 0.5 + 0.4 * np.asarray(d)

    pts, fi, bary = surface_samples(sphere, 2000, seed=4)
    n = sphere.normals_at(fi, bary)
    np.testing.assert_allclose(NormalViewQuery(fn)(pts, n), 0.5 - 0.4 * n, atol=1e-6)
    v1 = _top_view()
    R2 = np.array([[0.0, 1, 0], [0, 0, -1], [-1, 0, 0]])  # a camera on +x looking along -x
    v2 = TrainingView(make_T(R2, [0, 0, 400.0]), v1.cam_K, v1.height, v1.width)
    cov = coverage_from_views(sphere, [v1, v2])
    got = ViewAveragedQuery(fn, cov, max_views=4)(pts, n)
    s1, s2 = cov.seen_by(0, pts, n), cov.seen_by(1, pts, n)
    c1, c2 = invert_T(v1.T_m2c)[:3, 3], invert_T(v2.T_m2c)[:3, 3]
    unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)  # noqa: E731
    d1, d2 = unit(pts - c1), unit(pts - c2)
    both, only1, none = s1 & s2, s1 & ~s2, ~s1 & ~s2
    assert both.sum() > 50 and only1.sum() > 50 and none.sum() > 50
    np.testing.assert_allclose(got[both], 0.5 + 0.2 * (d1[both] + d2[both]), atol=1e-5)
    np.testing.assert_allclose(got[only1], 0.5 + 0.4 * d1[only1], atol=1e-5)
    np.testing.assert_allclose(got[none], 0.5 - 0.4 * n[none], atol=1e-5)
    # max_views=1: the first view that saw the point only
    got1 = ViewAveragedQuery(fn, cov, max_views=1)(pts, n)
    np.testing.assert_allclose(got1[both], 0.5 + 0.4 * d1[both], atol=1e-5)


def test_field_radiance_modes():
    import torch

    from texpose.texture.renders import field_radiance
    from texpose.texture.field import FieldConfig, TextureField
    from texpose.texture.frame import FieldFrame
    from texpose.texture.renders import surface_radiance

    torch.manual_seed(0)
    fld = TextureField(FieldConfig(geo_depth=2, geo_width=32, geo_skip=1, head_depth=1, head_width=32,
                                   texture_encoding="pe"), FieldFrame((0.0, 0.0, 0.0), 50.0, (30.0, 30.0, 30.0)))
    p = np.random.default_rng(0).uniform(-20, 20, (40, 3))
    d = np.tile([0.0, 0.0, 1.0], (40, 1))
    assert np.array_equal(field_radiance(fld, "point")(p, d), fld.query_static(p, d))
    assert np.array_equal(field_radiance(fld, "render", lighting="zero")(p, d),
                          surface_radiance(fld, p, d, lighting="zero"))
    with pytest.raises(ValueError, match="radiance"):
        field_radiance(fld, "splat")
