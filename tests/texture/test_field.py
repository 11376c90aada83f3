import math

import numpy as np
import pytest
import torch

from texpose.texture.field import FieldConfig, PositionalEncoding, TextureField, build_field, load_texture_field
from texpose.texture.frame import FieldFrame

SMALL = FieldConfig(geo_depth=4, geo_width=32, geo_skip=2, head_depth=2, head_width=32, n_images=3)


def test_positional_encoding_values():
    pe = PositionalEncoding(3)
    x = torch.tensor([[0.25, -0.5, 1.0]])
    y = pe(x)
    assert y.shape == (1, 3 * (1 + 2 * 3)) == (1, pe.out_dim(3))
    assert torch.allclose(y[0, :3], x[0])
    # layout: [x, sin(2^k x_d) for k, d], [cos ...]; check sin(4 * -0.5) and cos(2 * 1.0)
    sins, coss = y[0, 3:12].reshape(3, 3), y[0, 12:].reshape(3, 3)
    assert math.isclose(float(sins[2, 1]), math.sin(4 * -0.5), abs_tol=1e-6)
    assert math.isclose(float(coss[1, 2]), math.cos(2 * 1.0), abs_tol=1e-6)


def test_frame_round_trip_and_unit_ball():
    fr = FieldFrame.from_bbox(np.array([-10.0, 0.0, 5.0]), np.array([30.0, 20.0, 45.0]))
    corners = np.array([[x, y, z] for x in (-10, 30) for y in (0, 20) for z in (5, 45)], float)
    f = fr.to_field(corners)
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0)  # box corners on the unit sphere
    assert np.allclose(fr.to_model(f), corners)
    t = torch.tensor(corners, dtype=torch.float64)
    assert torch.allclose(fr.to_field(t), torch.tensor(f))
    lo, hi = fr.box_mm(1.25)
    assert np.allclose((hi - lo), 1.25 * np.array([40, 20, 40]))


def test_heads_ranges_and_skip():
    torch.manual_seed(0)
    fld = TextureField(SMALL, FieldFrame((0.0, 0.0, 0.0), 50.0, (30.0, 30.0, 30.0)))
    x = torch.rand(100, 3) * 2 - 1
    d = torch.nn.functional.normalize(torch.randn(100, 3), dim=-1)
    sigma, feat, enc = fld.geometry_at(x)
    assert sigma.shape == (100,) and (sigma >= 0).all() and feat.shape == (100, 32)
    # the skip layer takes [h, PE(x)]
    assert fld.geometry.layers[2].in_features == 32 + enc.shape[1]
    rgb = fld.static_rgb(feat, x, enc, d, fld.lighting_code(None))
    assert rgb.shape == (100, 3) and (rgb >= 0).all() and (rgb <= 1).all()
    rt, st, bt = fld.transient_out(feat, fld.transient_codes.weight[1])
    assert rt.shape == (100, 3) and (st >= 0).all() and (bt >= 0).all()
    # lighting codes change the static colour, view direction too
    with torch.no_grad():
        fld.lighting.weight[0] += 1.0
    a = fld.static_rgb(feat, x, enc, d, fld.lighting_code(0))
    b = fld.static_rgb(feat, x, enc, d, fld.lighting_code(1))
    assert (a - b).abs().max() > 1e-4
    with pytest.raises(ValueError):
        fld.lighting_code(7)


def test_query_static_api_and_checkpoint(tmp_path):
    torch.manual_seed(0)
    fld = TextureField(SMALL, FieldFrame((10.0, 0.0, 0.0), 50.0, (30.0, 30.0, 30.0)))
    pts = np.random.default_rng(0).uniform(-20, 20, (50, 3))
    dirs = np.tile([0.0, 0.0, 1.0], (50, 1))
    rgb = fld.query_static(pts, dirs)
    assert rgb.dtype == np.float32 and rgb.shape == (50, 3) and (rgb >= 0).all() and (rgb <= 1).all()
    # matches the branch evaluated by hand in field units (mean lighting code)
    xf = fld.frame.to_field(torch.tensor(pts, dtype=torch.float32))
    _, feat, enc = fld.geometry_at(xf)
    ref = fld.static_rgb(feat, xf, enc, torch.tensor(dirs, dtype=torch.float32), fld.lighting.weight.mean(0))
    assert np.allclose(rgb, ref.detach().numpy(), atol=1e-5)
    # un-normalised directions are normalised; torch in -> torch out
    rgb2 = fld.query_static(torch.tensor(pts), torch.tensor(dirs * 3.0))
    assert isinstance(rgb2, torch.Tensor) and np.allclose(rgb2.numpy(), rgb, atol=1e-5)
    p = tmp_path / "f.pt"
    torch.save(fld.state(), p)
    fld2 = load_texture_field(p)
    assert not fld2.training
    assert np.allclose(fld2.query_static(pts, dirs, lighting=2), fld.query_static(pts, dirs, lighting=2))
    with pytest.raises(ValueError, match="points_m and view_dirs_m"):
        fld.query_static(pts, dirs[:3])
    from texpose.data.io import DataError

    with pytest.raises(DataError, match="missing.pt: texture checkpoint not found"):
        load_texture_field(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"x": 1}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        load_texture_field(bad)


def test_texture_encodings_and_low_frequency_slice():
    from dataclasses import replace

    fr = FieldFrame((0.0, 0.0, 0.0), 50.0, (30.0, 30.0, 30.0))
    x = torch.rand(20, 3) * 2 - 1
    d = torch.nn.functional.normalize(torch.randn(20, 3), dim=-1)
    for enc, has_grid in (("pe", False), ("hashgrid", True), ("pe+hashgrid", True)):
        f = TextureField(replace(SMALL, texture_encoding=enc, grid_max_res=32), fr)
        assert (f.grid is not None) == has_grid and bool(f.grid_params()) == has_grid
        _, feat, pe = f.geometry_at(x)
        assert f.static_rgb(feat, x, pe, d, f.lighting_code(None)).shape == (20, 3)
    with pytest.raises(ValueError, match="texture_encoding"):
        TextureField(replace(SMALL, texture_encoding="fourier"), fr)
    # static_pe_freqs keeps x and the lowest k sin/cos bands of the geometry's PE
    f = TextureField(replace(SMALL, texture_encoding="pe", static_pe_freqs=2), fr)
    pe = f.pe_x(x)
    kept = pe[:, f.pe_keep]
    low = PositionalEncoding(2)(x)
    assert torch.allclose(kept, low)
    # checkpoints from before the hash grid rebuild as 'pe'
    st = TextureField(replace(SMALL, texture_encoding="pe"), fr).state()
    del st["field_config"]["texture_encoding"]
    assert build_field(st).grid is None


def test_grid_resolution_follows_the_pixel_footprint():
    from types import SimpleNamespace

    from texpose.texture.trainer import grid_resolution_for

    def view(z, f):
        T = np.eye(4)
        T[2, 3] = z
        return SimpleNamespace(T_m2c=T, K_crop=np.diag([f, f, 1.0]))

    ds = SimpleNamespace(views=[view(500.0, 250.0), view(500.0, 250.0), view(1000.0, 250.0)])
    # median footprint 2 mm per pixel; the grid spans 2 * 50 mm -> 50 cells
    assert grid_resolution_for(ds, 50.0) == 50
    assert grid_resolution_for(ds, 1.0) == 32  # clamped


def test_view_independent_static_head():
    from dataclasses import replace

    fr = FieldFrame((0.0, 0.0, 0.0), 50.0, (30.0, 30.0, 30.0))
    pts = np.random.default_rng(1).uniform(-20, 20, (30, 3))
    d1, d2 = np.tile([0.0, 0.0, 1.0], (30, 1)), np.tile([1.0, 0.0, 0.0], (30, 1))
    torch.manual_seed(0)
    on = TextureField(SMALL, fr)
    assert np.abs(on.query_static(pts, d1) - on.query_static(pts, d2)).max() > 1e-4
    off = TextureField(replace(SMALL, static_view_dirs=False), fr)
    assert off.static.mlp[0].in_features == on.static.mlp[0].in_features - on.pe_d.out_dim(3)
    assert np.array_equal(off.query_static(pts, d1), off.query_static(pts, d2))
    # the setting survives a checkpoint
    assert build_field(off.state()).cfg.static_view_dirs is False
