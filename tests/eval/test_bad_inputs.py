"""Inputs that cannot be scored (issue 39, items 1-4): estimates of images or objects the dataset
does not have, an empty results file, broken models_info.json entries, NaN and unknown categories
in detections. Each is an error naming the file, or a warning naming what was left out or assumed."""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pytest

from texpose.cli import main
from texpose.data.bop import BopDataset
from texpose.data.detections import Detection, read_detections
from texpose.data.io import DataError
from texpose.data.results import PoseEstimate, write_results
from texpose.eval.detections import evaluate_detections
from texpose.eval.evaluate import EvalConfig, evaluate


def _gt_estimates(scene, im: int, obj_id: int | None = None) -> list[PoseEstimate]:
    """Exact estimates of image ``im``'s GT instances (of ``obj_id`` only, if given)."""
    return [PoseEstimate(scene.scene_id, im, g.obj_id, 1.0, g.T_m2c) for g in scene.gt[im]
            if obj_id is None or g.obj_id == obj_id]


def _eval(lmo_root, results: Path, *extra: str) -> list[str]:
    return ["eval", "--dataset", str(lmo_root), "--results", str(results), *extra]


# ---------------------------------------------------------------- 1. rows that cannot be scored
def test_a_file_of_only_unscorable_rows_is_an_error(lmo_root, lmo_scene, tmp_path, capsys):
    im = lmo_scene.image_ids[0]
    T = lmo_scene.gt[im][0].T_m2c
    p = tmp_path / "r.csv"
    write_results(p, [PoseEstimate(2, 999999, 9, 1.0, T),    # an image the scene does not have
                      PoseEstimate(2, im, 99, 1.0, T)])      # an object the dataset does not know
    for extra in ((), ("--bop19",)):
        assert main(_eval(lmo_root, p, *extra)) == 1
        out, err = capsys.readouterr()
        assert f"texpose eval: error: {p}: none of the 2 estimates to evaluate can be scored" in err, err
        assert "1 of images without ground truth in their scene (scene 2 image 999999 object 9)" in err
        assert f"1 of objects the dataset has no model or models_info entry for (scene 2 image {im} object 99)" in err
        assert "valid BOP'19" not in out and "mean" not in out  # no table, no 'valid' verdict


def test_unscorable_rows_are_counted_and_named_in_a_warning(lmo, lmo_scene, tmp_path, caplog):
    im = lmo_scene.image_ids[0]
    ests = _gt_estimates(lmo_scene, im, 9) + [PoseEstimate(2, im, 99, 1.0, lmo_scene.gt[im][0].T_m2c)]
    with caplog.at_level(logging.WARNING):
        rep = evaluate(lmo, ests, EvalConfig(scene_ids=[2], im_ids=[im], obj_ids=None), source="r.csv")
    assert "r.csv: 1 of 2 estimates cannot be scored and are ignored: 1 of objects the dataset has no model" \
           in caplog.text and "scene 2 image %d object 99" % im in caplog.text
    # the scorable estimate is scored as before; the unknown object is no column of the report
    assert rep.per_object[9]["add_s_recall"] == 1.0 and 99 not in rep.per_object
    assert rep.to_json()["unscored"] == {"unknown_object": 1}


def test_rows_of_a_scene_the_dataset_lacks_are_named_and_a_scene_asked_for_must_exist(lmo, lmo_scene, caplog):
    im = lmo_scene.image_ids[0]
    ests = _gt_estimates(lmo_scene, im)[:1] + [PoseEstimate(77, im, 9, 1.0, lmo_scene.gt[im][0].T_m2c)]
    with caplog.at_level(logging.WARNING):
        rep = evaluate(lmo, ests, EvalConfig(), source="r.csv")
    assert "1 of 2 estimates cannot be scored" in caplog.text and "scene 77 image" in caplog.text
    assert rep.unscored == {"scene_not_in_dataset": [(77, im, 9)]}
    with pytest.raises(DataError, match="000077: scene folder not found"):
        evaluate(lmo, ests, EvalConfig(scene_ids=[2, 77]))


def test_an_object_its_image_does_not_show_is_named(lmo, lmo_scene, caplog):
    im, absent = next((i, o) for i in lmo_scene.image_ids for o in sorted(lmo.models_info)
                       if all(g.obj_id != o for g in lmo_scene.gt[i]))  # an object missing from an image
    ests = _gt_estimates(lmo_scene, im)[:1] + [PoseEstimate(2, im, absent, 1.0, lmo_scene.gt[im][0].T_m2c)]
    with caplog.at_level(logging.WARNING):
        evaluate(lmo, ests, EvalConfig(scene_ids=[2], im_ids=[im]))
    assert "of objects their image's ground truth does not show" in caplog.text


# ---------------------------------------------------------------- 2. no estimate at all: recall 0
def test_a_header_only_file_scores_every_instance_as_missed(lmo_root, lmo_scene, tmp_path, capsys):
    im = lmo_scene.image_ids[0]
    p = tmp_path / "r.csv"
    write_results(p, [])
    assert p.read_text().startswith("scene_id,im_id")
    assert main(_eval(lmo_root, p, "--scene-id", "2", "--images", str(im), "--out", str(tmp_path / "m.json"))) == 0
    mean_row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("mean"))
    assert mean_row.split()[1:3] == [str(len(lmo_scene.gt[im])), "0.0000"]  # n, add_s_recall: not nan
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["mean"]["add_s_recall"] == 0.0 and m["mean"]["n"] == len(lmo_scene.gt[im])
    assert sorted(int(k) for k in m["per_object"]) == sorted({g.obj_id for g in lmo_scene.gt[im]})
    assert all(v["n_found"] == 0 and v["add_s_recall"] == 0.0 for v in m["per_object"].values())


# ---------------------------------------------------------------- 3. models_info.json
def _dataset_with_models_info(lmo_root: Path, root: Path, edit) -> Path:
    """A dataset that links LM-O's files (read-only) but has its own models/models_info.json."""
    (root / "models").mkdir(parents=True)
    for p in (lmo_root / "models").glob("*.ply"):
        (root / "models" / p.name).symlink_to(p)
    for name in ("models_eval", "test", "camera.json", "test_targets_bop19.json"):
        (root / name).symlink_to(lmo_root / name)
    info = json.loads((lmo_root / "models" / "models_info.json").read_text())
    edit(info)
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    return root


@pytest.mark.parametrize("diameter", [0.0, -10.0, math.nan])
def test_a_diameter_that_is_not_positive_is_an_error(lmo_root, lmo_scene, tmp_path, capsys, diameter):
    root = _dataset_with_models_info(lmo_root, tmp_path / "ds", lambda d: d["9"].update(diameter=diameter))
    with pytest.raises(DataError, match=rf"models_info.json: object 9: diameter {diameter} is not a positive"):
        BopDataset(root)
    p = tmp_path / "r.csv"
    write_results(p, _gt_estimates(lmo_scene, lmo_scene.image_ids[0], 9))
    assert main(_eval(root, p)) == 1
    assert "models_info.json: object 9: diameter" in capsys.readouterr().err


def test_a_symmetric_object_without_an_entry_is_named_and_what_was_assumed(lmo_root, lmo_scene, tmp_path, caplog):
    root = _dataset_with_models_info(lmo_root, tmp_path / "ds", lambda d: d.pop("10"))
    im = next(i for i in lmo_scene.image_ids if any(g.obj_id == 10 for g in lmo_scene.gt[i]))
    with caplog.at_level(logging.WARNING):
        rep = evaluate(BopDataset(root), _gt_estimates(lmo_scene, im, 10), EvalConfig(scene_ids=[2], im_ids=[im]))
    assert "no entry for object 10" in caplog.text and "ADD, not ADD-S" in caplog.text
    assert "diameter is taken from its model points" in caplog.text
    assert rep.per_object[10]["symmetric"] is False and rep.per_object[10]["add_s_recall"] == 1.0


# ---------------------------------------------------------------- 4. detections
@pytest.mark.parametrize("field, value", [("bbox", [10.0, math.nan, 30.0, 40.0]), ("score", math.nan),
                                          ("bbox", [10.0, 20.0, math.inf, 40.0])])
def test_nan_in_a_detection_is_an_error(tmp_path, lmo_root, capsys, field, value):
    rec = {"scene_id": 2, "image_id": 3, "category_id": 9, "bbox": [10.0, 20.0, 30.0, 40.0], "score": 0.9}
    rec[field] = value
    p = tmp_path / "d.json"
    p.write_text(json.dumps([rec]))  # json writes NaN / Infinity, and reads them back
    with pytest.raises(DataError, match=r"d.json: detection 0: NaN or infinite value in bbox"):
        read_detections(p)
    assert main(["eval-detections", "--dataset", str(lmo_root), "--detections", str(p)]) == 1
    assert "d.json: detection 0: NaN or infinite" in capsys.readouterr().err


def test_unknown_categories_are_named_in_a_warning(lmo_root, lmo_scene, caplog):
    ds = BopDataset(lmo_root)
    im = lmo_scene.image_ids[0]
    dets = [Detection(2, im, g.obj_id, list(inf.bbox_obj), 0.9)
            for g, inf in zip(lmo_scene.gt[im], lmo_scene.gt_info[im]) if g.obj_id == 9]
    with caplog.at_level(logging.WARNING):
        ev = evaluate_detections(dets + [Detection(2, im, 77, [1.0, 2.0, 30.0, 40.0], 0.8)], ds, obj_ids=[9],
                                 im_ids=[im], source="d.json")
    assert "d.json: 1 detections of unknown category_id(s) [77] are not scored" in caplog.text
    assert ev["per_object"][9]["ap50"] == 1.0

