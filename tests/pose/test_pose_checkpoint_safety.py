"""Pose checkpoints are data (issue 53): load_checkpoint / read_checkpoint, the trainer's resume and
`texpose predict --checkpoint` refuse a file whose pickle would run code (in one line naming it; the
code never runs); what PoseTrainer writes loads with weights_only=True, and checkpoints of the format
before (numpy scalars in them) still load and resume."""
import pickle
from dataclasses import replace

import numpy as np
import pytest
import torch

from texpose.cli import main
from texpose.data.io import DataError
from texpose.pose.config import PoseModelConfig, PoseTrainConfig
from texpose.pose.crops import NocsBox
from texpose.pose.objects import ObjectModel
from texpose.pose.synth import synth_crops
from texpose.pose.train import CKPT_NAME, PoseTrainer, load_checkpoint, model_from_checkpoint, read_checkpoint

from .conftest import tiny_synth_config




def assert_refused(msg: str, path, marker) -> None:
    assert msg.startswith(f"{path}: ") and "\n" not in msg and "never runs code" in msg, msg
    assert not marker.exists(), "the checkpoint's code ran"


@pytest.fixture
def setup(textured_mesh):
    bank = synth_crops(textured_mesh, 8, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    obj = ObjectModel.from_mesh(1, textured_mesh)
    # numpy numbers, as a mesh's own measures are: they must not reach the checkpoint as numpy objects
    obj = ObjectModel(1, NocsBox(obj.nocs.center, np.float64(obj.nocs.diag)), np.float64(obj.diameter))
    cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), batch_size=4, iterations=2,
                          threads=1, log_every=1)
    return cfg, obj, bank


@pytest.mark.parametrize("how", ["shell", "python-in-checkpoint", "raw-pickle"])
def test_load_and_read_checkpoint_refuse_code(tmp_path, how, write_evil):
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker, how)
    with pytest.raises(DataError) as e:
        load_checkpoint(evil)
    assert_refused(str(e.value), evil, marker)
    assert "not a texpose pose checkpoint" in str(e.value)
    with pytest.raises(DataError) as e:
        read_checkpoint(evil, "detector checkpoint")
    assert_refused(str(e.value), evil, marker)


def test_resume_refuses_an_evil_checkpoint(setup, tmp_path, write_evil):
    cfg, obj, bank = setup
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "out" / CKPT_NAME, marker)
    with pytest.raises(DataError) as e:
        PoseTrainer(cfg, [obj], bank, tmp_path / "out", progress=False)
    assert_refused(str(e.value), evil, marker)
    # as a fine-tune's init_checkpoint
    with pytest.raises(DataError) as e:
        PoseTrainer(replace(cfg, init_checkpoint=str(evil)), [obj], bank, tmp_path / "ft", progress=False)
    assert_refused(str(e.value), evil, marker)


def test_predict_cli_refuses_an_evil_checkpoint(tiny_bop, tmp_path, capsys, write_evil):
    marker = tmp_path / "ran"
    evil = write_evil(tmp_path / "evil.pt", marker)
    rc = main(["predict", "--checkpoint", str(evil), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--out", str(tmp_path / "pred"), "--threads", "1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "texpose predict: error:" in ln]
    assert len(lines) == 1
    assert_refused(lines[0].split("texpose predict: error: ", 1)[1], evil, marker)


def test_a_fresh_checkpoint_is_plain_data_and_round_trips(setup, tmp_path):
    cfg, obj, bank = setup
    PoseTrainer(cfg, [obj], bank, tmp_path, progress=False).train()
    ck = torch.load(tmp_path / CKPT_NAME, weights_only=True)  # no numpy global allowed: plain data only
    assert type(ck["objects"][0]["diameter"]) is float and type(ck["objects"][0]["nocs_diag"]) is float
    assert ck["iteration"] == 2 and len(ck["history"]) == 2 and ck["rng"]["bit_generator"] == "PCG64"
    model, objects = model_from_checkpoint(load_checkpoint(tmp_path / CKPT_NAME))
    assert objects[0].diameter == pytest.approx(obj.diameter)
    tr = PoseTrainer(replace(cfg, iterations=3), [obj], bank, tmp_path, progress=False)
    assert tr.iteration == 2 and tr.rng.bit_generator.state == ck["rng"]
    tr.train()
    assert load_checkpoint(tmp_path / CKPT_NAME)["iteration"] == 3


def test_an_old_format_checkpoint_still_loads_and_resumes(setup, tmp_path):
    """Before issue 53 a checkpoint could hold numpy scalars (an object's diameter, history values):
    data, which still loads under weights_only."""
    cfg, obj, bank = setup
    PoseTrainer(cfg, [obj], bank, tmp_path, progress=False).train()
    ck = torch.load(tmp_path / CKPT_NAME, weights_only=True)
    ck["objects"] = [{**d, "nocs_diag": np.float64(d["nocs_diag"]), "diameter": np.float64(d["diameter"]),
                      "nocs_center": np.asarray(d["nocs_center"])} for d in ck["objects"]]
    ck["history"] = [{k: np.float32(v) if isinstance(v, float) else v for k, v in h.items()} for h in ck["history"]]
    ck["elapsed"] = np.float64(ck["elapsed"])
    torch.save(ck, tmp_path / CKPT_NAME)  # what the code wrote before
    with pytest.raises(pickle.UnpicklingError):
        torch.load(tmp_path / CKPT_NAME, weights_only=True)  # numpy objects: not plain data
    old = load_checkpoint(tmp_path / CKPT_NAME)
    assert isinstance(old["objects"][0]["diameter"], np.float64)
    model_from_checkpoint(old)
    tr = PoseTrainer(replace(cfg, iterations=3), [obj], bank, tmp_path, progress=False)
    assert tr.iteration == 2
    tr.train()
    new = torch.load(tmp_path / CKPT_NAME, weights_only=True)  # written again: plain data
    assert new["iteration"] == 3 and all(type(h["total"]) is float for h in new["history"])
