"""Texture checkpoints are data (issue 53): load_texture_field, the trainer's loader (pretrained
checkpoints, resume of pretraining and texture learning), `texpose bake --field` and `texpose
learn-texture --pretrained` refuse a file whose pickle would run code (one line naming it; the code
never runs); what the trainers write loads with weights_only=True, and texture checkpoints of the
format before (numpy arrays and numpy dict keys of pose refinement) still load and resume."""
import pickle

import numpy as np
import pytest
import torch

from texpose.cli import main
from texpose.data.io import DataError
from texpose.geometry.raycast import MeshRaycaster
from texpose.texture.config import FieldConfig, PretrainConfig, RefineConfig, TextureConfig
from texpose.texture.data import TextureDataset
from texpose.texture.field import load_texture_field
from texpose.texture.trainer import TextureTrainer, load_pretrained, pretrain_geometry

from conftest import CAM_K, write_tiny_bop

CROP = 32
TINY_FIELD = FieldConfig(geo_depth=2, geo_width=16, geo_skip=1, head_width=16)
TINY_PRE = dict(iters=2, rays=64, n_views=2, view_size=16, progress=False, field=TINY_FIELD)




def assert_refused(msg: str, path, marker) -> None:
    assert msg.startswith(f"{path}: ") and "\n" not in msg and "never runs code" in msg, msg
    assert not marker.exists(), "the checkpoint's code ran"


def cli_error(capsys, command: str) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if f"texpose {command}: error:" in ln]
    assert len(lines) == 1, err
    return lines[0].split(f"texpose {command}: error: ", 1)[1]


@pytest.fixture
def tiny(scene):
    cad, _, imgs, _, T_noisy = scene
    caster = MeshRaycaster(cad)
    ds = TextureDataset([TextureDataset.make_view(i, imgs[i], CAM_K, T_noisy[i], caster, None, crop_size=CROP)
                         for i in range(3)], cad, caster, CROP)
    cfg = TextureConfig(iters=3, batch_images=2, use_adv=False, use_reg=False, progress=False, ckpt_every=0,
                        refine=RefineConfig(enabled=True))
    return cad, ds, cfg


@pytest.mark.parametrize("how", ["shell", "python-texture", "raw-pickle"])
def test_field_and_pretrained_loaders_refuse_code(tmp_path, how, write_evil):
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker, how)
    with pytest.raises(DataError) as e:
        load_texture_field(evil)
    assert_refused(str(e.value), evil, marker)
    assert "not a texpose texture checkpoint" in str(e.value)
    with pytest.raises(DataError) as e:
        load_pretrained(evil)
    assert_refused(str(e.value), evil, marker)
    assert "not a texpose pretrained checkpoint" in str(e.value)


def test_resume_refuses_evil_checkpoints(tiny, tmp_path, write_evil):
    cad, ds, cfg = tiny
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "out" / "pretrain.pt", marker)
    with pytest.raises(DataError) as e:
        pretrain_geometry(cad, PretrainConfig(**TINY_PRE), tmp_path / "out")
    assert_refused(str(e.value), evil, marker)
    pre = pretrain_geometry(cad, PretrainConfig(**TINY_PRE))
    evil = write_evil(tmp_path / "out" / "texture.pt", marker, "python-texture")
    with pytest.raises(DataError) as e:
        TextureTrainer(pre, ds, cfg, tmp_path / "out").try_resume()
    assert_refused(str(e.value), evil, marker)


def test_bake_and_learn_texture_cli_refuse_evil_checkpoints(scene, tmp_path, capsys, write_evil):
    root = write_tiny_bop(scene, tmp_path / "ds", tmp_path / "poses.json")
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker)
    common = ["--dataset", str(root), "--scene-id", "1", "--obj-id", "1", "--poses", str(tmp_path / "poses.json"),
              "--crop-size", "32", "--threads", "1"]
    assert main(["bake", *common, "--field", str(evil), "--out", str(tmp_path / "bake")]) == 1
    assert_refused(cli_error(capsys, "bake"), evil, marker)
    assert main(["learn-texture", *common, "--pretrained", str(evil), "--out", str(tmp_path / "lt")]) == 1
    assert_refused(cli_error(capsys, "learn-texture"), evil, marker)


def test_fresh_checkpoints_are_plain_data_and_round_trip(tiny, tmp_path):
    cad, ds, cfg = tiny
    pre = pretrain_geometry(cad, PretrainConfig(**TINY_PRE), tmp_path)
    torch.load(tmp_path / "pretrain.pt", weights_only=True)  # no numpy global allowed: plain data only
    load_pretrained(tmp_path / "pretrain.pt")
    tr = TextureTrainer(pre, ds, cfg, tmp_path)
    tr.train(resume=False)
    # refinement state keyed by numpy view indices (np.flatnonzero), as training makes it
    tr.guarded[np.int64(1)] = "kept"
    tr.iou0[np.int64(1)] = np.float64(0.75)
    tr.save()
    st = torch.load(tmp_path / "texture.pt", weights_only=True)
    assert st["active"] == [True, True, True] and st["guarded"] == {1: "kept"} and type(st["iou0"][1]) is float
    again = TextureTrainer(pre, ds, cfg, tmp_path)
    assert again.try_resume() and again.iteration == 3
    assert again.active.dtype == bool and again.active.tolist() == tr.active.tolist()
    assert np.array_equal(again.residual, tr.residual, equal_nan=True) and again.guarded == {1: "kept"}
    assert again.iou0 == {1: 0.75}
    f = load_texture_field(tmp_path / "texture.pt")
    assert f.lighting.weight.shape[0] == 3


def test_old_format_texture_checkpoints_still_load_and_resume(tiny, tmp_path):
    """Before issue 53 a texture checkpoint held pose refinement's flags as numpy arrays, numpy view
    indices as dict keys, and a frame of numpy floats: data, which still loads under weights_only."""
    cad, ds, cfg = tiny
    pre = pretrain_geometry(cad, PretrainConfig(**TINY_PRE), tmp_path)
    tr = TextureTrainer(pre, ds, cfg, tmp_path)
    tr.train(resume=False)
    st = torch.load(tmp_path / "texture.pt", weights_only=True)
    st.update(active=np.array([True, False, True]), residual=np.array([0.01, np.nan, 0.02]),
              dropped={np.int64(1): "colour residual"}, guarded={np.int64(2): "IoU"},
              iou0={np.int64(2): np.float64(0.9)},
              frame={**st["frame"], "radius_mm": np.float64(st["frame"]["radius_mm"])})
    torch.save(st, tmp_path / "texture.pt")  # what the code wrote before
    with pytest.raises(pickle.UnpicklingError):
        torch.load(tmp_path / "texture.pt", weights_only=True)  # numpy objects: not plain data
    f = load_texture_field(tmp_path / "texture.pt")
    assert f.frame.radius_mm == pytest.approx(pre.frame.radius_mm)
    old = TextureTrainer(pre, ds, cfg, tmp_path)
    assert old.try_resume() and old.iteration == 3
    assert old.active.tolist() == [True, False, True] and np.isnan(old.residual[1])
    assert old.dropped == {1: "colour residual"} and old.guarded == {2: "IoU"} and old.iou0 == {2: 0.9}
    old.save()  # written again: plain data
    new = torch.load(tmp_path / "texture.pt", weights_only=True)
    assert new["active"] == [True, False, True] and new["dropped"] == {1: "colour residual"}
