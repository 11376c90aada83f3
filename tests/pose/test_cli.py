"""`texpose train-pose` / `texpose predict` smoke test on the tiny BOP dataset."""
import json

import numpy as np
import pytest

from texpose.cli import main
from texpose.data.bop import BopDataset
from texpose.data.io import read_mask
from texpose.data.results import read_results
from texpose.pose.calibrate import DepthCalibration
from texpose.pose.train import load_checkpoint


def test_train_pose_and_predict_cli(tiny_bop, tmp_path, capsys):
    out = tmp_path / "model"
    rc = main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(out), "--synth-crops", "24",
               "--iterations", "2", "--batch-size", "4", "--input-size", "32", "--threads", "1", "--quiet"])
    assert rc == 0
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["iteration"] == 2 and ck["obj_ids"] == [1] and ck["config"]["num_synth"] == 24
    # fine-tune from it on the BOP scene's own GT crops (as the self-supervision loop does)
    rc = main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(tmp_path / "ft"),
               "--train-dataset", str(tiny_bop), "--train-split", "test", "--fine-tune", str(out / "checkpoint.pt"),
               "--iterations", "2", "--batch-size", "4", "--input-size", "32", "--threads", "1", "--quiet"])
    assert rc == 0
    ft = load_checkpoint(tmp_path / "ft" / "checkpoint.pt")
    assert ft["config"]["lr"] == 1e-4 and ft["config"]["fine_tune"] is True

    dets = [{"scene_id": 0, "image_id": 2, "category_id": 1, "bbox": [50, 30, 40, 40], "score": 0.9},
            {"scene_id": 0, "image_id": 2, "category_id": 1, "bbox": [60, 40, 30, 30], "score": 0.5},
            {"scene_id": 0, "image_id": 5, "category_id": 1, "bbox": [40, 20, 50, 50], "score": 1.0}]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    pred = tmp_path / "pred"
    rc = main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--detections", str(tmp_path / "dets.json"), "--out", str(pred), "--threads", "1", "--quiet"])
    assert rc == 0
    assert (pred / "results.csv").is_file()
    ests = read_results(pred / "results.csv")  # an untrained model may fail PnP: no row, never a bad one
    assert all(e.scene_id == 0 and e.obj_id == 1 and e.im_id in (2, 5) for e in ests)
    index = json.loads((pred / "000000" / "mask_visib_index.json").read_text())
    assert [(m["im_id"], m["est_idx"]) for m in index["masks"]] == [(2, 0), (2, 1), (5, 0)]
    for m in index["masks"]:
        assert read_mask(pred / "000000" / m["file"]).shape == (120, 160)
    assert (pred / "run_info_predict.json").is_file()

    # GT boxes (benchmark mode), a bad detections file, a missing checkpoint
    rc = main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--images", "1,2", "--out", str(tmp_path / "pred_gt"), "--threads", "1", "--quiet"])
    assert rc == 0
    idx = json.loads((tmp_path / "pred_gt" / "000000" / "mask_visib_index.json").read_text())
    assert sorted(m["im_id"] for m in idx["masks"]) == [1, 2]
    (tmp_path / "bad.json").write_text(json.dumps([{"image_id": 1, "bbox": [1, 2, 3]}]))
    capsys.readouterr()
    rc = main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--detections", str(tmp_path / "bad.json"), "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "bad.json: detection 0" in err
    rc = main(["predict", "--checkpoint", str(tmp_path / "nope.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--out", str(tmp_path / "x"), "--quiet"])
    assert rc == 1 and "pose checkpoint not found" in capsys.readouterr().err


def test_predict_cli_writes_the_trained_models_poses(trained, tiny_bop, tmp_path, capsys):
    """`texpose predict` from GT boxes with a trained model: a pose for (nearly) every box, the same
    poses as the library call, and `texpose eval` of them far better than chance."""
    from texpose.pose.predict import predict_dataset

    _, ck, ds, _ = trained
    rc = main(["predict", "--checkpoint", str(ck), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--out", str(tmp_path / "cli"), "--threads", "1", "--quiet"])
    assert rc == 0
    ests = read_results(tmp_path / "cli" / "results.csv")
    assert len(ests) >= 14 and {e.im_id for e in ests} <= set(range(16)), len(ests)
    lib = read_results(predict_dataset(ck, BopDataset(tiny_bop), [0], tmp_path / "lib", progress=False))
    assert [(e.im_id, e.obj_id) for e in ests] == [(e.im_id, e.obj_id) for e in lib]
    np.testing.assert_allclose([e.T_m2c for e in ests], [e.T_m2c for e in lib], atol=1e-9)
    capsys.readouterr()
    assert main(["eval", "--dataset", str(tiny_bop), "--results", str(tmp_path / "cli" / "results.csv"),
                 "--out", str(tmp_path / "m.json")]) == 0
    m = json.loads((tmp_path / "m.json").read_text())["per_object"]["1"]
    assert m["n"] == 16 and m["proj2d_recall"] >= 0.5 and m["median_re_deg"] < 20.0, m


def test_patch_pnp_head_modes(tiny_bop, tmp_path, capsys):
    out = tmp_path / "head"
    assert main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(out), "--synth-crops", "8",
                 "--iterations", "1", "--batch-size", "4", "--input-size", "32", "--patch-pnp", "--amodal-mask",
                 "--threads", "1", "--quiet"]) == 0
    for mode in ("head", "hybrid"):
        assert main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop),
                     "--scene-id", "0", "--images", "0,1", "--pose", mode, "--out", str(tmp_path / mode),
                     "--threads", "1", "--quiet"]) == 0
    head = read_results(tmp_path / "head" / "results.csv")
    assert len(head) == 2  # the head always answers
    assert all(np.isfinite(e.T_m2c).all() and e.T_m2c[2, 3] > 0 for e in head)
    # a depth calibration (as eval/selfsup/calibration.json) scales the translations, nothing else
    DepthCalibration({1: 1.1}, {1: 40}, {1: (1.0, 1.2)}).save(tmp_path / "calibration.json")
    assert main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
                 "--images", "0,1", "--pose", "head", "--out", str(tmp_path / "cal"), "--threads", "1", "--quiet",
                 "--depth-calibration", str(tmp_path / "calibration.json")]) == 0
    cal = read_results(tmp_path / "cal" / "results.csv")
    np.testing.assert_allclose([e.T_m2c[:3, 3] for e in cal], [1.1 * e.T_m2c[:3, 3] for e in head], rtol=1e-6)
    np.testing.assert_allclose([e.T_m2c[:3, :3] for e in cal], [e.T_m2c[:3, :3] for e in head], atol=1e-6)
    (tmp_path / "bad_cal.json").write_text('{"objects": {"1": {"scale": 0.1}}}')
    capsys.readouterr()
    assert main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id", "0",
                 "--out", str(tmp_path / "y"), "--quiet", "--depth-calibration", str(tmp_path / "bad_cal.json")]) == 1
    assert "bad_cal.json: depth factors" in capsys.readouterr().err
    # a PnP-only model cannot serve the head modes: clear error
    plain = tmp_path / "plain"
    assert main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(plain), "--synth-crops",
                 "8", "--iterations", "1", "--batch-size", "4", "--input-size", "32", "--threads", "1",
                 "--no-patch-pnp", "--no-amodal-mask", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["predict", "--checkpoint", str(plain / "checkpoint.pt"), "--dataset", str(tiny_bop),
                 "--scene-id", "0", "--pose", "head", "--out", str(tmp_path / "x"), "--quiet"]) == 1
    assert "Patch-PnP head" in capsys.readouterr().err
    # the silhouette fit of the translation needs the amodal mask: trained with --amodal-mask, not without
    assert main(["predict", "--checkpoint", str(plain / "checkpoint.pt"), "--dataset", str(tiny_bop),
                 "--scene-id", "0", "--refine", "silhouette", "--out", str(tmp_path / "x"), "--quiet"]) == 1
    assert "amodal mask" in capsys.readouterr().err
    for refine in ("silhouette", "none"):
        assert main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop),
                     "--scene-id", "0", "--images", "0,1", "--pose", "hybrid", "--refine", refine,
                     "--out", str(tmp_path / refine), "--threads", "1", "--quiet"]) == 0
    fit, raw = (read_results(tmp_path / r / "results.csv") for r in ("silhouette", "none"))
    np.testing.assert_allclose([e.T_m2c[:3, :3] for e in fit], [e.T_m2c[:3, :3] for e in raw], atol=1e-9)
    # the default (auto): the silhouette fit where the model has the amodal mask, none where it has not
    assert main(["predict", "--checkpoint", str(out / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id",
                 "0", "--images", "0,1", "--pose", "hybrid", "--out", str(tmp_path / "auto"), "--threads", "1",
                 "--quiet"]) == 0
    auto = read_results(tmp_path / "auto" / "results.csv")
    np.testing.assert_allclose([e.T_m2c for e in auto], [e.T_m2c for e in fit], atol=1e-9)
    assert main(["predict", "--checkpoint", str(plain / "checkpoint.pt"), "--dataset", str(tiny_bop), "--scene-id",
                 "0", "--images", "0,1", "--out", str(tmp_path / "auto_plain"), "--threads", "1", "--quiet"]) == 0


def test_train_pose_clutter_and_glossy_flags_reach_the_config():
    import argparse

    from texpose.pose.cli import add_pose_parsers, recipe_from_args

    ap = argparse.ArgumentParser()
    add_pose_parsers(ap.add_subparsers(dest="cmd"))
    base = ["train-pose", "--dataset", "D", "--obj-ids", "9", "--out", "O"]
    rec = recipe_from_args(ap.parse_args(base), [9], (550.0, 1250.0))  # the CPU recipe: both
    assert rec.augment.backgrounds == "clutter" and (rec.p_specular, rec.object_jitter) == (0.5, 0.3)
    mild = recipe_from_args(ap.parse_args(base + ["--augment", "mild"]), [9], (550.0, 1250.0))
    assert mild.augment.backgrounds == "procedural"
    cfg = recipe_from_args(ap.parse_args(base + ["--clutter", "--glossy", "--augment", "strong"]), [9], (550.0, 1250.0))
    assert cfg.augment.backgrounds == "clutter" and cfg.augment.p_dropout == 0.5  # strong, over clutter
    assert (cfg.p_specular, cfg.object_jitter) == (0.5, 0.3)
    own = recipe_from_args(ap.parse_args(base + ["--augment", "mild", "--clutter", "--backgrounds", "photos"]), [9],
                           (550.0, 1250.0))
    assert own.augment.background_dir == "photos" and own.augment.backgrounds == "procedural"


def test_train_pose_textured_models_and_bf16_reach_the_config(tmp_path, monkeypatch):
    import argparse

    from texpose.data.io import DataError
    from texpose.pose.cli import add_pose_parsers, recipe_from_args

    monkeypatch.chdir(tmp_path)  # paths the user gives are relative to the current folder
    ap = argparse.ArgumentParser()
    add_pose_parsers(ap.add_subparsers(dest="cmd"))
    base = ["train-pose", "--dataset", "D", "--obj-ids", "9,5", "--out", "O"]
    cfg = recipe_from_args(ap.parse_args(base), [9, 5], (550.0, 1250.0))
    assert cfg.textured_models == [] and cfg.bf16 is False
    cfg = recipe_from_args(ap.parse_args(base + ["--textured-models", "a.ply,sub/b.ply", "--textured-crops", "50",
                                                 "--bf16", "auto"]), [9, 5], (550.0, 1250.0))
    assert cfg.textured_models == [str(tmp_path / "a.ply"), str(tmp_path / "sub" / "b.ply")]
    assert cfg.num_textured == 50 and cfg.bf16 is None
    with pytest.raises(DataError, match=r"--textured-models: one mesh per object of --obj-ids \[9, 5\], got 1"):
        recipe_from_args(ap.parse_args(base + ["--textured-models", "a.ply"]), [9, 5], (550.0, 1250.0))
