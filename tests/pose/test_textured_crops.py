"""Ray-cast crops of another look of a dataset's object (train-pose's textured_models, what the loop's
fine-tuning trains on): the textured mesh's colours, the CAD model's labels, checked inputs."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from texpose.config import derive_seed
from texpose.data.bop import BopDataset
from texpose.data.io import DataError
from texpose.pose.config import PoseModelConfig, PoseTrainConfig
from texpose.pose.run import load_objects, textured_bank, training_synth_config
from texpose.pose.synth import synth_bank


def _copy(lmo_root, path, colour=None, shift_mm=0.0):
    """The duck's CAD model with all vertices in one colour (or none), optionally moved."""
    tm = trimesh.load(lmo_root / "models" / "obj_000009.ply", process=False)
    kw = {}
    if colour is not None:
        kw["vertex_colors"] = np.tile(np.array([*colour, 255], np.uint8), (len(tm.vertices), 1))
    trimesh.Trimesh(tm.vertices + shift_mm, tm.faces, process=False, **kw).export(path)
    return str(path)


def _cfg(models, n=6):
    return PoseTrainConfig(obj_ids=[9], model=PoseModelConfig(input_size=32), views="upper", num_synth=0,
                           textured_models=models, num_textured=n)


def test_textured_crops_take_the_meshes_colours_and_the_cad_models_labels(lmo_root, tmp_path):
    ds = BopDataset(lmo_root)
    red = _copy(lmo_root, tmp_path / "red.ply", (200, 0, 0))
    cfg = _cfg([red])
    objs, casters = load_objects(ds, [9])
    synth = replace(training_synth_config(ds, cfg), p_occluder=0.0)
    bank = textured_bank(cfg, ds, objs, [casters[0].mesh], synth, tmp_path, True, 1, False)
    assert len(bank) == 6 and set(bank.obj_index.tolist()) == {0}
    # the colours are the red copy's: light and tint scale the channels, zero stays zero
    covered = bank.fg == 255
    px = bank.rgb[covered]
    assert covered.sum() > 500 and (px[:, 0] > 20).mean() > 0.9 and px[:, 1:].max() == 0
    # the same draws of the CAD model give the CAD's (yellow) colours and exactly the same labels
    cad = synth_bank([casters[0].mesh], [objs[0].syms], 6, 32, derive_seed(0, "textured_crops"), synth,
                     boxes=[objs[0].nocs], progress=False)
    assert (cad.rgb[cad.fg == 255][:, 1] > 20).mean() > 0.9
    for key in ("mask", "mask_visib", "xyz", "K_crop", "T_m2c"):
        np.testing.assert_array_equal(getattr(bank, key), getattr(cad, key), err_msg=key)
    # cached in OUT by the meshes' content: a rerun reads it, another colour is another file
    files = sorted(tmp_path.glob("textured_crops_*.npz"))
    assert len(files) == 1
    again = textured_bank(cfg, ds, objs, [casters[0].mesh], synth, tmp_path, True, 1, False)
    np.testing.assert_array_equal(again.rgb, bank.rgb)
    blue = _copy(lmo_root, tmp_path / "blue.ply", (0, 0, 200))
    textured_bank(_cfg([blue]), ds, objs, [casters[0].mesh], synth, tmp_path, True, 1, False)
    assert len(list(tmp_path.glob("textured_crops_*.npz"))) == 2


def test_textured_models_are_checked(lmo_root, tmp_path):
    ds = BopDataset(lmo_root)
    objs, casters = load_objects(ds, [9])
    synth = training_synth_config(ds, _cfg([]))

    def bank(path):
        return textured_bank(_cfg([path]), ds, objs, [casters[0].mesh], synth, tmp_path, True, 1, False)
    with pytest.raises(DataError, match=r"moved.ply: its bounds differ from .*obj_000009.ply's by 5.0 mm"):
        bank(_copy(lmo_root, tmp_path / "moved.ply", (200, 0, 0), shift_mm=5.0))
    with pytest.raises(DataError, match=r"plain.ply: textured model of object 9 has neither vertex colours nor"):
        bank(_copy(lmo_root, tmp_path / "plain.ply"))
    with pytest.raises(ValueError, match=r"missing.ply: model file not found"):
        bank(str(tmp_path / "missing.ply"))
    with pytest.raises(ValueError, match=r"textured_models: one per object of obj_ids \[9\], got 2"):
        _cfg(["a.ply", "b.ply"])


def test_emission_shows_the_colour_unlit_and_draws_nothing_when_off(lmo_root, tmp_path):
    """emission (1, 1): the crop is the mesh's colour times the light's tint only (no Lambert term), so brighter
    than lit; (0, 0) draws no number, so the CAD crops stay the crops they were."""
    ds = BopDataset(lmo_root)
    red = _copy(lmo_root, tmp_path / "red.ply", (200, 0, 0))
    objs, casters = load_objects(ds, [9])
    synth = replace(training_synth_config(ds, _cfg([red])), p_occluder=0.0, tint=0.0, supersample=1)
    lit = textured_bank(_cfg([red]), ds, objs, [casters[0].mesh], synth, tmp_path, True, 1, False)
    unlit = textured_bank(replace(_cfg([red]), textured_emission=(1.0, 1.0)), ds, objs, [casters[0].mesh], synth,
                          tmp_path, True, 1, False)
    np.testing.assert_array_equal(lit.mask, unlit.mask)  # the same poses
    px = unlit.rgb[unlit.fg == 255]
    assert np.abs(px[:, 0].astype(int) - 200).max() <= 1  # 200 / 255 exactly, unlit
    assert lit.rgb[lit.fg == 255][:, 0].mean() < px[:, 0].mean() - 20
    assert len(list(tmp_path.glob("textured_crops_*_em1-1_*.npz"))) == 1
    with pytest.raises(ValueError, match=r"textured_emission: need 0 <= lo <= hi <= 1"):
        replace(_cfg([red]), textured_emission=(0.8, 0.5))
