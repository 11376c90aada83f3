"""One model for a dataset's objects: restricting it to some of them, its crops, the loop reusing it,
and the recipe `texpose train-pose` runs with no option."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from texpose.cli import build_parser, main
from texpose.data.io import DataError
from texpose.pose.bank import CropBank
from texpose.pose.config import PoseModelConfig, PoseTrainConfig, pose_recipe
from texpose.pose.objects import ObjectModel
from texpose.pose.synth import synth_bank, synth_crops
from texpose.pose.train import load_checkpoint, model_from_checkpoint, select_objects
from texpose.runinfo import to_jsonable

from .conftest import tiny_synth_config

IDS = [1, 5, 9]


@pytest.fixture
def three_object_checkpoint(textured_mesh, tmp_path):
    """A checkpoint of an untrained 3-object PoseNet (random but fixed weights) with the ray-cast
    crops of the three objects beside it, as `texpose train-pose` leaves them."""
    from texpose.pose.model import PoseNet

    cfg = PoseModelConfig(input_size=32, num_objects=3, patch_pnp=True)
    torch.manual_seed(0)
    net = PoseNet(cfg)
    with torch.no_grad():  # distinct heads, so a wrong channel would show
        net.head.weight.normal_()
        net.head.bias.normal_()
    objs = [replace(ObjectModel.from_mesh(1, textured_mesh), obj_id=o) for o in IDS]
    ck = {"model": net.state_dict(), "model_config": to_jsonable(cfg), "obj_ids": IDS,
          "objects": [o.to_dict() for o in objs], "iteration": 7}
    d = tmp_path / "dataset_model"
    d.mkdir()
    torch.save(ck, d / "checkpoint.pt")
    rng = np.random.default_rng(0)
    banks = [synth_crops(textured_mesh, 3, 32, rng, tiny_synth_config(), i, progress=False) for i in range(3)]
    CropBank.concat(banks).save(d / "synth_crops_32_3_upper_s0.npz")
    return d / "checkpoint.pt", net


def test_select_objects_keeps_each_objects_outputs(three_object_checkpoint):
    path, full = three_object_checkpoint
    sub = select_objects(load_checkpoint(path), [9, 1])
    assert sub["obj_ids"] == [9, 1] and [o["obj_id"] for o in sub["objects"]] == [9, 1]
    model, objs = model_from_checkpoint(sub)
    assert model.cfg.num_objects == 2 and [o.obj_id for o in objs] == [9, 1]
    full.eval()
    x = torch.rand(4, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        for new, old in ((0, 2), (1, 0)):
            a = model(x, torch.full((4,), new))
            b = full(x, torch.full((4,), old))
            for k in ("mask_logits", "xyz", "rot6d_allo", "site"):
                torch.testing.assert_close(a[k], b[k])
    with pytest.raises(DataError, match=r"knows objects \[1, 5, 9\]; \[8\] asked for"):
        select_objects(load_checkpoint(path), [9, 8])


def test_synth_bank_is_the_same_with_any_number_of_workers(textured_mesh):
    from dataclasses import fields

    args = ([textured_mesh, textured_mesh], [None, None], 4, 32, 3, tiny_synth_config())
    one, two = synth_bank(*args, workers=1, progress=False), synth_bank(*args, workers=2, progress=False)
    for f in fields(CropBank):
        np.testing.assert_array_equal(getattr(one, f.name), getattr(two, f.name))
    assert one.obj_index.tolist() == [0] * 4 + [1] * 4
    assert not np.array_equal(one.rgb[0], one.rgb[4])  # every crop its own generator
    assert one.mask_visib.any(axis=(1, 2)).all()


def test_crop_bank_select_reindexes():
    n = 6
    bank = CropBank(rgb=np.zeros((n, 4, 4, 3), np.uint8), fg=None, mask_visib=np.zeros((n, 2, 2), bool),
                    mask=np.zeros((n, 2, 2), bool), xyz=np.zeros((n, 2, 2, 3), np.float32),
                    K_crop=np.arange(n)[:, None, None] * np.ones((n, 3, 3)), T_m2c=np.zeros((n, 4, 4)),
                    obj_index=np.array([0, 1, 2, 0, 1, 2]))
    sel = bank.select([2, 0])
    assert sel.obj_index.tolist() == [1, 0, 1, 0]
    assert sel.K_crop[:, 0, 0].tolist() == [0, 2, 3, 5] and sel.fg is None


def test_loop_restricts_a_dataset_model_to_its_objects(three_object_checkpoint, tiny_bop, tmp_path):
    """`texpose selfsup --pose-model` with a model of more objects: stage (1) writes the run's
    sub-model and its share of the ray-cast crops (what the fine-tuning reuses)."""
    from texpose.pipeline import config_from_dict
    from texpose.pipeline.stages import given_model

    path, _ = three_object_checkpoint
    cfg = config_from_dict({"dataset": str(tiny_bop), "scene_id": 0, "obj_ids": [5], "train_images": [0],
                            "test_images": [1], "out": str(tmp_path / "run"), "pose_model": str(path)})
    d = tmp_path / "pretrain"
    d.mkdir()
    res = given_model(cfg, d)
    ck = load_checkpoint(res["checkpoint"])
    assert ck["obj_ids"] == [5] and ck["selected_from"]["obj_ids"] == IDS and res["selected_from"] == str(path)
    crops = CropBank.load(res["synth_cache"])
    assert len(crops) == 3 and set(crops.obj_index.tolist()) == {0}
    np.testing.assert_array_equal(crops.rgb, CropBank.load(path.parent / "synth_crops_32_3_upper_s0.npz").rgb[3:6])
    same = given_model(replace(cfg, obj_ids=IDS), tmp_path / "other")  # the same objects: used as it is
    assert same["checkpoint"] == str(path)
    with pytest.raises(DataError, match=r"checkpoint.pt: the pose model knows objects \[1, 5, 9\]; \[2\]"):
        given_model(replace(cfg, obj_ids=[2]), d)


def test_runs_share_one_pretrained_model_of_the_dataset(lmo_root, tmp_path):
    """pose_objects + models_dir: the first run pretrains the model of both objects in models_dir,
    the second finds it; each run's stage (1) is that model restricted to its own object."""
    from texpose.pipeline import config_from_dict
    from texpose.pipeline import stages as S
    from texpose.pipeline.loop import open_run

    base = {"dataset": str(lmo_root), "scene_id": 2, "train_images": [3], "test_images": [8], "threads": 1,
            "progress": False, "pose_objects": [5, 9], "models_dir": str(tmp_path / "models"),
            "pose": {"num_synth": 6, "iterations": 2, "batch_size": 4, "model": {"input_size": 32}},
            "render": {"cad_frames": 0}}
    runs = {}
    for oid in (9, 5):
        run = open_run(config_from_dict({**base, "obj_ids": [oid], "out": str(tmp_path / f"run{oid}")}))
        runs[oid] = (run, S.pretrain(run, S.cad_renders(run)))
    (r9, p9), (r5, p5) = runs[9], runs[5]
    assert len(r9.models.ran) == 1 and r9.models.ran[0].startswith("pose_model-")
    assert r5.models.ran == [] and r5.models.skipped == r9.models.ran
    for oid, pre in ((9, p9), (5, p5)):
        ck = load_checkpoint(pre.result["checkpoint"])
        assert ck["obj_ids"] == [oid] and ck["selected_from"]["obj_ids"] == [5, 9]
        assert set(CropBank.load(pre.result["synth_cache"]).obj_index.tolist()) == {0}
    tc = r5.cfg.finetune_pose(p5.result["checkpoint"])  # the fine-tuning trains the run's object
    assert tc.obj_ids == [5] and tc.model.num_objects == 1 and r5.cfg.pose.obj_ids == [5, 9]
    with pytest.raises(DataError, match=r"pose_objects: must hold every object of obj_ids, \[1\] missing"):
        config_from_dict({**base, "obj_ids": [1], "out": str(tmp_path / "x")}).resolved()


def test_train_pose_defaults_are_the_cpu_recipe(tmp_path):
    from texpose.pose.cli import recipe_from_args

    argv = ["train-pose", "--dataset", str(tmp_path), "--obj-ids", "1,5", "--out", str(tmp_path / "o")]
    cfg = recipe_from_args(build_parser().parse_args(argv), [1, 5], (550.0, 1250.0))
    rec = pose_recipe("cpu")
    assert cfg.minutes is None and cfg.iterations == rec.iterations == 8000
    assert cfg.model == replace(rec.model, num_objects=2) and cfg.model.patch_pnp
    assert (cfg.num_synth, cfg.views, cfg.batch_size, cfg.device) == (3000, "upper", 32, "cpu")
    over = recipe_from_args(build_parser().parse_args(argv + ["--iterations", "50", "--input-size", "128",
                                                              "--no-patch-pnp", "--views", "sphere"]),
                            [1, 5], (550.0, 1250.0))
    assert (over.iterations, over.model.input_size, over.model.patch_pnp, over.views) == (50, 128, False, "sphere")
    assert cfg.model.amodal_mask and cfg.augment.p_dropout == 0 and cfg.augment.backgrounds == "clutter"
    assert (cfg.p_specular, cfg.object_jitter) == (0.5, 0.3)
    no_amodal = recipe_from_args(build_parser().parse_args(argv + ["--no-amodal-mask"]), [1, 5], (550.0, 1250.0))
    assert not no_amodal.model.amodal_mask
    assert (cfg.encoder_lr, cfg.freeze_encoder, cfg.refresh_workers, cfg.supersample) == (None, False, 0, 2)
    enc = recipe_from_args(build_parser().parse_args(argv + ["--encoder-lr", "1e-4", "--freeze-encoder",
                                                             "--refresh-workers", "1", "--augment", "strong",
                                                             "--amodal-mask"]), [1, 5], (550.0, 1250.0))
    assert (enc.encoder_lr, enc.freeze_encoder, enc.refresh_workers) == (1e-4, True, 1)
    assert enc.model.amodal_mask and enc.augment.p_dropout > 0 and enc.augment.backgrounds == "mixed"
    assert cfg.scenes.render.denoise == "none"  # the scene renders' quality: fast unless asked
    clean = recipe_from_args(build_parser().parse_args(argv + ["--scene-quality", "clean"]), [1, 5], (550.0, 1250.0))
    assert (clean.scenes.render.samples, clean.scenes.render.denoise, clean.scenes.render.coords) == (8, "oidn", False)
    gpu = pose_recipe("gpu")
    assert (gpu.model.input_size, gpu.model.output_size, gpu.device) == (256, 128, "cuda")
    assert isinstance(gpu, PoseTrainConfig)


def test_gpu_preset_without_cuda_says_so_before_any_work(tiny_bop, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # as here, also on a machine with a GPU
    rc = main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(tmp_path / "g"),
               "--preset", "gpu", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "device 'cuda'" in err and "sees no CUDA device" in err and "--device cpu" in err
    assert not (tmp_path / "g").exists()  # nothing ray cast, nothing written
