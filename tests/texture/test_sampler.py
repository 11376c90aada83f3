import numpy as np
import pytest
import torch

from texpose.geometry.raycast import MeshRaycaster
from texpose.texture.rays import cast, render_rays_chunked
from texpose.texture.sampler import SamplerConfig, dense_samples, ray_box, shell_samples

from conftest import CAM_K, IMG_H, IMG_W


def test_ray_box():
    o = torch.tensor([[0.0, 0.0, -10.0], [5.0, 5.0, -10.0]])
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    tn, tf, ok = ray_box(o, d, torch.tensor([-1.0, -1, -1]), torch.tensor([1.0, 1, 1]))
    assert ok.tolist() == [True, False]
    assert torch.allclose(tn[0], torch.tensor(9.0)) and torch.allclose(tf[0], torch.tensor(11.0))


def test_shell_samples_placement():
    o = torch.zeros(3, 3)
    d = torch.tensor([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.0, 1.0]])
    lo, hi = torch.tensor([-20.0, -20, 80]), torch.tensor([20.0, 20, 120])
    t_hit = torch.tensor([95.0, 98.0, 0.0])
    hit = torch.tensor([True, True, False])
    cfg = SamplerConfig(n_shell=6, shell_eps=0.1, n_front=2)
    g = torch.Generator().manual_seed(0)
    t, dt = shell_samples(o, d, t_hit, hit, lo, hi, cfg, radius_mm=20.0, generator=g)
    assert t.shape == (3, 8)
    eps = 0.1 * 20.0 / d.norm(dim=-1)
    assert ((t[:2, 2:] >= (t_hit - eps)[:2, None]) & (t[:2, 2:] <= (t_hit + eps)[:2, None])).all()
    assert (t[:2, :2] <= (t_hit - eps)[:2, None]).all() and (t[:2, :2] >= 80.0).all()
    assert (torch.diff(t, dim=1) >= 0).all()  # sorted along every ray
    assert torch.allclose(dt[0, 2:].sum(), 2 * eps[0])  # bins tile the shell exactly
    assert (t[2] >= 80).all() and (t[2] <= 120).all() and torch.allclose(dt[2].sum(), torch.tensor(40.0))
    td, dd = dense_samples(o, d, lo, hi, 16)
    assert torch.allclose(dd[0].sum(), torch.tensor(40.0))


def test_shell_matches_dense_rendering(pretrained, scene):
    """The shell sampler renders what 128 dense samples through the box render."""
    cad, _, _, T_gt, _ = scene
    caster = MeshRaycaster(cad)
    rays, gb = cast(caster, T_gt[0], CAM_K, IMG_H, IMG_W)
    win = caster.pixel_window(T_gt[0], CAM_K, IMG_H, IMG_W, margin=3)
    u0, v0, u1, v1 = win
    idx = torch.from_numpy((np.arange(v0, v1)[:, None] * IMG_W + np.arange(u0, u1)[None]).reshape(-1))
    sub = rays[idx]
    fld = pretrained
    # static branch with fresh heads (as the texture learner starts) and the pretraining branch
    for mode in ("pretrain", "static"):
        sh = render_rays_chunked(fld, sub, mode, SamplerConfig())
        de = render_rays_chunked(fld, sub, mode, SamplerConfig(), dense=128)
        hit = sub.hit
        dop = (sh.opacity[hit] - de.opacity[hit]).abs()
        assert dop.mean() < 0.06 and dop.median() < 0.02  # differences only at grazing silhouette rays
        assert (sh.opacity[~hit] - de.opacity[~hit]).abs().mean() < 0.05
        assert (sh.rgb - de.rgb).abs().mean() < 0.03
        both = hit & (de.opacity > 0.5)
        assert (sh.depth[both] - de.depth[both]).abs().median() < 1.0  # mm
    # and it is the right geometry: opaque on the CAD silhouette, depth at the CAD surface
    assert sh.opacity[hit].mean() > 0.9 and sh.opacity[~hit].mean() < 0.1
    assert (sh.depth[hit] - sub.t_hit[hit]).abs().median() < 2.0


def test_skipping_empty_samples_keeps_the_rendering(pretrained, scene):
    """With frozen geometry the static head is only queried where alpha > skip_alpha."""
    import copy

    from texpose.texture.rays import render_rays

    cad, _, _, T_gt, _ = scene
    rays, _ = cast(MeshRaycaster(cad), T_gt[0], CAM_K, IMG_H, IMG_W)
    fld = copy.deepcopy(pretrained)
    fld.freeze_geometry()
    light = fld.lighting_code(None)
    a = render_rays(fld, rays, "static", SamplerConfig(), light, skip_alpha=1e-4).full
    b = render_rays(fld, rays, "static", SamplerConfig(), light, skip_alpha=0.0).full
    assert (a.rgb - b.rgb).abs().max() < 8 * 1e-4
    assert torch.equal(a.opacity, b.opacity)


def _render_on_cad_hits(fld, cad, T, min_opacity: float):
    """The field's render at T, the CAD G-buffer and its hit pixels where the field is opaque enough."""
    from texpose.texture.renders import render_view

    caster = MeshRaycaster(cad)
    fr = render_view(fld, caster, T, CAM_K, IMG_H, IMG_W)
    gb = caster.render(T, CAM_K, IMG_H, IMG_W)
    return fr, gb, gb.hit & (fr.mask > min_opacity)


def test_surface_radiance_reproduces_the_field_render(pretrained, scene):
    """Baking from renders: the static colour along each pixel's camera ray through its CAD
    hit point is what render_view shows there (un-premultiplied)."""
    import copy

    from texpose.texture.renders import surface_radiance

    cad, _, _, T_gt, _ = scene
    fld = copy.deepcopy(pretrained)
    fld.freeze_geometry()
    T = T_gt[1]
    fr, gb, m = _render_on_cad_hits(fld, cad, T, 0.5)
    p = gb.xyz_m[m]
    c_m = -T[:3, :3].T @ T[:3, 3]  # camera centre in the model frame
    d = p - c_m
    rgb = surface_radiance(fld, p, d)
    assert rgb.shape == (m.sum(), 3) and rgb.dtype == np.float32
    assert np.abs(rgb - fr.rgb[m]).max() < 1e-3
    # along another direction the colour changes (the static head sees PE(d)), and the point
    # query is a different estimate than the shell integral
    other = surface_radiance(fld, p, -gb.normal_c[m] @ T[:3, :3])
    assert np.abs(other - rgb).max() > 1e-4
    with pytest.raises(ValueError, match="points_m and view_dirs_m"):
        surface_radiance(fld, p, d[:2])


def test_surface_colour_renders_the_head_at_the_cad_hit(pretrained, scene):
    """static_colour='surface': a CAD-hit pixel shows the static head at its hit point, so
    the bake (a query at surface points) reproduces the renders; misses still composite."""
    from texpose.texture.renders import surface_radiance
    from texpose.texture.trainer import texture_field_from_pretrained

    cad, _, _, T_gt, _ = scene
    torch.manual_seed(0)
    fld = texture_field_from_pretrained(pretrained, 4, static_colour="surface", static_view_dirs=False)
    with torch.no_grad():  # a non-trivial head
        for q in fld.static.parameters():
            q.add_(0.3 * torch.randn_like(q))
    T = T_gt[2]
    fr, gb, m = _render_on_cad_hits(fld, cad, T, 0.05)
    p = gb.xyz_m[m]
    normals = -gb.normal_c[m] @ T[:3, :3]
    baked = fld.query_static(p, normals)  # any direction: view independent
    assert np.abs(baked - fr.rgb[m]).max() < 1e-3
    assert np.abs(surface_radiance(fld, p, normals) - baked).max() < 1e-6
    assert fr.rgb[m].std() > 0.02
    # the volume field differs from its point queries (the shell colour varies in depth)
    vol = texture_field_from_pretrained(pretrained, 4, static_view_dirs=False)
    vol.load_state_dict(fld.state_dict())
    fv, _, _ = _render_on_cad_hits(vol, cad, T, 0.05)
    assert np.abs(fv.rgb[m] - baked).max() > 1e-2
    # the paper's per-sample rendering still applies to rays that miss the CAD
    assert fr.mask[~gb.hit].max() > 0 and torch.equal(torch.tensor(fr.mask), torch.tensor(fv.mask))
    with pytest.raises(ValueError, match="static_colour"):
        texture_field_from_pretrained(pretrained, 4, static_colour="splat")


def test_unpremultiply_hits_and_fill_holes():
    from texpose.texture.rays import _unpremultiply
    from texpose.texture.volume import Composite

    rgb = torch.tensor([[0.2, 0.1, 0.0], [0.0, 0.0, 0.0], [0.3, 0.3, 0.3]])
    op = torch.tensor([0.5, 0.0, 0.5])
    hit = torch.tensor([True, True, False])
    c = Composite(rgb, op, torch.zeros(3), None, torch.zeros(3, 1))
    fill = torch.tensor([[1.0, 1.0, 1.0], [0.6, 0.5, 0.4], [0.0, 0.0, 0.0]])
    out = _unpremultiply(c, hit, fill).rgb
    assert torch.allclose(out[0], torch.tensor([0.4, 0.2, 0.0]))   # colour / opacity
    assert torch.allclose(out[1], fill[1])                          # a hole shows the fill colour
    assert torch.equal(out[2], rgb[2])                              # misses stay on black
    assert torch.equal(_unpremultiply(c, hit).rgb[1], torch.zeros(3))
    assert torch.equal(out, _unpremultiply(c, hit, fill).rgb) and torch.equal(c.opacity, op)


def test_bf16_autocast_renders_like_fp32_and_auto_follows_the_hardware(pretrained, scene, monkeypatch):
    """bf16 (forced on, emulated where the CPU lacks it) changes the render by rounding only;
    ``None`` picks bf16 only where the CPU runs it natively."""
    from texpose.texture import rays as R

    cad, _, _, T_gt, _ = scene
    rb, _ = cast(MeshRaycaster(cad), T_gt[0], CAM_K, IMG_H, IMG_W)
    hit = rb.hit
    a = R.render_rays(pretrained, rb, "pretrain", SamplerConfig(), bf16=False).full
    b = R.render_rays(pretrained, rb, "pretrain", SamplerConfig(), bf16=True).full
    assert b.rgb.dtype == torch.float32
    assert (a.rgb - b.rgb).abs().median() < 0.02
    assert (a.opacity[hit] - b.opacity[hit]).abs().median() < 0.02
    assert (a.depth[hit] - b.depth[hit]).abs().median() < 2.0  # mm
    for native, want in ((False, False), (True, True)):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda n=native: n)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
        assert R.resolve_bf16(None, "cpu") is want
        assert R.resolve_bf16(True, "cpu") is True and R.resolve_bf16(False, "cpu") is False
