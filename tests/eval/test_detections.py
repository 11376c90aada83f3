"""2D detection metrics on hand-made cases: a perfect detector, a box at IoU 0.4, ignored instances."""
import numpy as np
import pytest

from texpose.data.bop import BopDataset
from texpose.data.detections import Detection, read_detections, write_detections
from texpose.data.io import DataError
from texpose.eval.detections import average_precision, box_iou, evaluate_detections, match_image


def _gt(ds, sid=2):
    scene = ds.scene(sid)
    return [(im, g.obj_id, inf) for im in scene.image_ids[:6] for g, inf in zip(scene.gt[im], scene.gt_info[im])]


def test_a_perfect_detector_scores_1_and_a_box_at_iou_04_scores_0(lmo_root):
    ds = BopDataset(lmo_root)
    gts = [(im, o, inf) for im, o, inf in _gt(ds) if inf.visib_fract >= 0.1]
    perfect = [Detection(2, im, o, list(inf.bbox_obj), 0.9) for im, o, inf in gts]
    ims = sorted({im for im, _, _ in gts})
    ev = evaluate_detections(perfect, ds, obj_ids=sorted({o for _, o, _ in gts}), im_ids=ims)
    # every target of these images was hit; over the whole scene the other images' targets are misses
    for o, v in ev["per_object"].items():
        if v["n_gt"]:
            assert v["ap"] == pytest.approx(1.0) and v["ap50"] == 1.0 and v["recall50"] == 1.0, (o, v)
    assert ev["targets"] == "test_targets_bop19.json"
    whole = evaluate_detections(perfect, ds, obj_ids=[gts[0][1]])
    assert 0 < whole["per_object"][gts[0][1]]["recall50"] < 0.1
    # a box of IoU 0.4 with its target: shifted by 3/7 of its width
    im, o, inf = gts[0]
    x, y, w, h = inf.bbox_obj
    dx = 3 * w / 7
    shifted = Detection(2, im, o, [x + dx, y, w, h], 0.9)
    assert box_iou([shifted.bbox], [inf.bbox_obj])[0, 0] == pytest.approx(0.4)
    ev = evaluate_detections([shifted], ds, obj_ids=[o], im_ids=[im])
    assert ev["per_object"][o]["ap50"] == 0.0 and ev["per_object"][o]["recall50"] == 0.0


def test_matches_to_barely_visible_instances_are_ignored():
    gt = np.array([[0, 0, 10, 10], [50, 50, 10, 10]], float)
    ignore = np.array([False, True])
    dets = [Detection(0, 0, 1, [0, 0, 10, 10], 0.5), Detection(0, 0, 1, [50, 50, 10, 10], 0.9),
            Detection(0, 0, 1, [100, 100, 5, 5], 0.7)]
    assert match_image(dets, gt, ignore, 0.5) == [1, -1, 0]
    # the ignored match is dropped: the hit ranks below one false positive -> AP = 0.5 (COCO 101 points)
    assert average_precision(np.array([0.5, 0.7]), np.array([1.0, 0.0]), 1) == pytest.approx(0.5)
    assert average_precision(np.array([0.9]), np.array([1.0]), 1) == 1.0
    assert average_precision(np.zeros(0), np.zeros(0), 3) == 0.0


def test_detections_round_trip_and_bad_files_are_named(tmp_path, caplog):
    dets = [Detection(2, 3, 9, [1.5, 2.0, 30.0, 40.0], 0.8, 0.12)]
    p = write_detections(tmp_path / "d.json", dets)
    assert read_detections(p) == dets
    (tmp_path / "bad.json").write_text('[{"scene_id": 2, "image_id": 3, "category_id": 9, "bbox": [1, 2, 0, 4]}]')
    with pytest.raises(DataError, match=r"bad.json: detection 0: bbox .* has no area"):
        read_detections(tmp_path / "bad.json")
    (tmp_path / "obj.json").write_text('{"a": 1}')
    with pytest.raises(DataError, match="obj.json: expected a JSON list"):
        read_detections(tmp_path / "obj.json")
    (tmp_path / "empty.json").write_text("[]")
    assert read_detections(tmp_path / "empty.json") == []
    assert "empty.json: no detections" in caplog.text


def test_eval_detections_cli(lmo_root, tmp_path, capsys):
    import json

    from texpose.cli import main

    ds = BopDataset(lmo_root)
    gts = [(im, o, inf) for im, o, inf in _gt(ds) if inf.visib_fract >= 0.1]
    write_detections(tmp_path / "d.json", [Detection(2, im, o, list(inf.bbox_obj), 0.9) for im, o, inf in gts])
    assert main(["eval-detections", "--dataset", str(lmo_root), "--detections", str(tmp_path / "d.json"),
                 "--images", ",".join(str(im) for im in sorted({im for im, _, _ in gts})),
                 "--out", str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "| **mean** | 100.0 | 100.0 | 100.0 | 100.0 | |" in out
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["mean"]["ap50"] == 1.0 and m["n_images"] == 6
