"""End to end on a generated object: pretrain (shared fixture) + learn from noisy poses."""
import argparse
import os

import numpy as np
import pytest
import torch

from texpose.data.io import read_json
from texpose.geometry.raycast import MeshRaycaster
from texpose.texture.cli import add_learn_texture_parser
from texpose.texture.data import TextureDataset
from texpose.texture.field import load_texture_field
from texpose.texture.renders import render_view
from texpose.texture.trainer import TextureConfig, TextureTrainer

from conftest import CAM_K, write_tiny_bop

CROP = 32


def _psnr(a, b, m):
    return float(-10 * np.log10(((a - b) ** 2)[m].mean()))


def _views(cad, imgs, poses, ids, caster):
    return [TextureDataset.make_view(i, imgs[i], CAM_K, poses[i], caster, None, crop_size=CROP) for i in ids]


@pytest.mark.slow
def test_learns_texture_from_noisy_poses(pretrained, scene, tmp_path):
    cad, real, imgs, T_gt, T_noisy = scene
    caster = MeshRaycaster(cad)
    ds = TextureDataset(_views(cad, imgs, T_noisy, range(6), caster), cad, caster, CROP)
    cfg = TextureConfig(iters=int(os.environ.get("E2E_ITERS", 120)), batch_images=4, patch=16, progress=False, ckpt_every=0, seed=1,
                        lr=5e-3, lr_end=5e-4)  # the toy object tolerates a faster rate
    tr = TextureTrainer(pretrained, ds, cfg, tmp_path)
    hist = tr.train()
    assert np.mean(hist["mse"][-15:]) < 0.6 * hist["mse"][0]
    assert set(hist) >= {"rec", "logbeta", "sigma_t", "adv_g", "adv_d", "r1", "reg", "total"}
    # held-out views at GT poses: learned texture beats the CAD colours clearly
    gains = []
    for i in (6, 7):
        v = TextureDataset.make_view(i, imgs[i], CAM_K, T_gt[i], caster, None, crop_size=CROP)
        r = render_view(tr.field, caster, T_gt[i], CAM_K, 0, 0, crop=v.crop)
        m = r.cad_hit & v.mask
        gains.append(_psnr(r.rgb, v.rgb, m) - _psnr(r.cad_rgb, v.rgb, m))
    print("PSNR gain over CAD colours (dB):", gains)
    assert np.mean(gains) > 3.0, gains
    # geometry stayed frozen: the pretrained density is unchanged
    x = torch.rand(64, 3) * 2 - 1
    assert torch.allclose(tr.field.geometry_at(x)[0], pretrained.geometry_at(x)[0])
    # outputs: checkpoint loadable by the baking API, loss curves, run info
    f = load_texture_field(tmp_path / "texture.pt")
    pts, d = np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1))
    assert np.allclose(f.query_static(pts, d), tr.field.query_static(pts, d), atol=1e-6)
    assert (tmp_path / "texture_losses.png").stat().st_size > 1000
    assert read_json(tmp_path / "run_info_learn_texture.json")["config"]["iters"] == cfg.iters


def test_resume_continues_where_it_stopped(pretrained, scene, tmp_path):
    cad, _, imgs, _, T_noisy = scene
    caster = MeshRaycaster(cad)
    ds = TextureDataset(_views(cad, imgs, T_noisy, range(3), caster), cad, caster, CROP)
    cfg = TextureConfig(iters=6, batch_images=2, use_adv=False, use_reg=False, progress=False, ckpt_every=3)
    TextureTrainer(pretrained, ds, cfg, tmp_path).train()
    cfg2 = TextureConfig(iters=9, batch_images=2, use_adv=False, use_reg=False, progress=False, ckpt_every=3)
    tr = TextureTrainer(pretrained, ds, cfg2, tmp_path)
    assert tr.try_resume() and tr.iteration == 6
    h = tr.train(resume=False)
    assert len(h["iter"]) == 9 and h["iter"][-1] == 8
    ds2 = TextureDataset(_views(cad, imgs, T_noisy, range(1, 4), caster), cad, caster, CROP)
    with pytest.raises(ValueError, match="other images"):
        TextureTrainer(pretrained, ds2, cfg2, tmp_path).try_resume()


def test_cli_on_a_tiny_bop_dataset(scene, tmp_path, caplog):
    cad, real, imgs, T_gt, T_noisy = scene
    root = write_tiny_bop(scene, tmp_path / "ds", tmp_path / "initial_poses.json")
    p = argparse.ArgumentParser()
    add_learn_texture_parser(p.add_subparsers())
    out = tmp_path / "out"
    args = p.parse_args(["learn-texture", "--dataset", str(root), "--scene-id", "1", "--obj-id", "1",
                         "--poses", str(tmp_path / "initial_poses.json"), "--out", str(out),
                         "--pretrain-iters", "3", "--iters", "3", "--crop-size", "32", "--batch-images", "2",
                         "--geo-width", "32", "--head-width", "32", "--threads", "1"])
    with caplog.at_level("WARNING"):
        assert args.func(args) == 0
    assert "CAD silhouette" in caplog.text  # no masks given: said so in the log
    for name in ("pretrain.pt", "texture.pt", "texture_losses.png", "pretrain_losses.png", "comparison_grid.png",
                 "run_info_learn_texture.json", "run_info_pretrain_texture.json"):
        assert (out / name).is_file(), name
    f = load_texture_field(out / "texture.pt")
    assert f.lighting.weight.shape[0] == 3


def test_pretraining_refuses_to_resume_another_configuration(scene, tmp_path):
    from texpose.texture.field import FieldConfig
    from texpose.texture.trainer import PretrainConfig, pretrain_geometry

    cad = scene[0]
    small = dict(iters=2, rays=64, n_views=2, view_size=16, progress=False)
    pretrain_geometry(cad, PretrainConfig(field=FieldConfig(geo_depth=2, geo_width=16, geo_skip=1), **small), tmp_path)
    # texture-head settings do not matter to the pretrained part
    fld = pretrain_geometry(cad, PretrainConfig(field=FieldConfig(geo_depth=2, geo_width=16, geo_skip=1,
                                                                  grid_levels=3), **small), tmp_path)
    assert fld.cfg.grid_levels == 3
    with pytest.raises(ValueError, match="another geometry configuration"):
        pretrain_geometry(cad, PretrainConfig(field=FieldConfig(geo_depth=2, geo_width=32, geo_skip=1), **small),
                          tmp_path)
