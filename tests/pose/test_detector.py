"""The 2D detector: targets, losses, decoding, a tiny training that finds its objects, the CLI."""
import json

import numpy as np
import pytest
import torch

from texpose.pose.detector.config import DetectConfig, DetectorModelConfig, DetectorTrainConfig
from texpose.pose.detector.data import Frame, collate, zoomed
from texpose.eval.detections import box_iou
from texpose.pose.detector.model import CenterNet, decode, detector_losses, draw_targets


def test_targets_peak_at_each_box_centre_and_ignore_the_barely_visible():
    boxes = np.array([[16, 8, 16, 24], [40, 20, 12, 8], [0, 0, 20, 20]], np.float32)  # x, y, w, h
    t = draw_targets(boxes, np.array([0, 1, 0]), np.array([False, False, True]), 2, 12, 16, 4)
    assert t["heat"].shape == (2, 12, 16) and t["heat"].max() == 1
    assert t["heat"][0, 5, 6] == 1 and t["heat"][1, 6, 11] == 1          # centres (24, 20) and (46, 24) / 4
    assert list(t["cell"]) == [5 * 16 + 6, 6 * 16 + 11]
    np.testing.assert_allclose(t["size"], [[4, 6], [3, 2]])
    np.testing.assert_allclose(t["offset"], [[0, 0], [0.5, 0]])
    assert t["ignore"][0, 0:5, 0:5].all() and not t["ignore"][1].any() and not t["ignore"][0, 5, 6]


def test_zoom_moves_the_boxes_with_the_pixels():
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[10:20, 30:40] = 255
    f = Frame(rgb, np.array([[30, 10, 10, 10]], np.float32), np.array([0]), np.array([False]))
    img, b = zoomed(f, (64, 48), 1.5, np.random.default_rng(0))
    ys, xs = np.nonzero(img[..., 0] > 127)
    assert abs(xs.min() - b[0, 0]) <= 1 and abs(ys.min() - b[0, 1]) <= 1
    assert abs(xs.max() + 1 - b[0, 0] - b[0, 2]) <= 1 and abs(b[0, 2] - 15) < 1e-4


def test_decode_returns_the_encoded_boxes():
    h, w = 12, 16
    t = draw_targets(np.array([[16, 8, 16, 24]], np.float32), np.array([0]), np.array([False]), 1, h, w, 4)
    logit = torch.logit(torch.from_numpy(t["heat"]).clamp(1e-4, 1 - 1e-4))[None]
    size = torch.zeros(1, 2, h, w)
    size[0, :, 5, 6] = torch.tensor([4.0, 6.0])
    out = {"heat": logit, "size": size, "offset": torch.zeros(1, 2, h, w)}
    (dets,) = decode(out, DetectConfig(top_k=3), 4, (2.0, 2.0))
    assert len(dets) == 1 and dets[0][0] == 0 and dets[0][2] > 0.99
    np.testing.assert_allclose(dets[0][1], [32, 16, 32, 48])  # input pixels x 2
    # a size head that says 0 (untrained) still gives a box with an area: one input pixel
    out["size"][:] = -1.0
    (dets,) = decode(out, DetectConfig(top_k=3), 4, (2.0, 2.0))
    np.testing.assert_allclose(dets[0][1][2:], [2.0, 2.0])


def test_box_iou():
    np.testing.assert_allclose(box_iou([[0, 0, 10, 10]], [[0, 0, 10, 10], [5, 0, 10, 10], [20, 20, 1, 1]]),
                               [[1.0, 5 / 15, 0.0]])


def _square_frames(n, rng):
    frames = []
    for _ in range(n):
        rgb = (rng.random((96, 128, 3)) * 80).astype(np.uint8)
        boxes, classes = [], []
        for c, colour in ((0, (250, 40, 40)), (1, (40, 40, 250))):
            s = int(rng.integers(14, 26))
            x, y = int(rng.integers(0, 128 - s)), int(rng.integers(0, 96 - s))
            rgb[y:y + s, x:x + s] = colour
            boxes.append([x, y, s, s])
            classes.append(c)
        frames.append(Frame(rgb, np.array(boxes, np.float32), np.array(classes), np.zeros(2, bool)))
    return frames


def test_a_tiny_training_finds_its_objects(tmp_path):
    from texpose.pose.augment import AugmentConfig
    from texpose.pose.detector.train import DetectorTrainer, detector_from_checkpoint, load_detector

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    cfg = DetectorTrainConfig(obj_ids=[3, 7], model=DetectorModelConfig(input_width=64, input_height=48),
                              augment=AugmentConfig(enabled=False), zoom=(1.0, 1.0), iterations=150,
                              batch_size=8, lr=2e-3, threads=1, log_every=10)
    ck = DetectorTrainer(cfg, _square_frames(24, rng), tmp_path, progress=False).train()
    hist = json.loads((tmp_path / "history.json").read_text())
    assert hist[-1]["heat"] < 0.5 * hist[0]["heat"]
    assert (tmp_path / "loss_curve.png").is_file() and (tmp_path / "run_info_train_detector.json").is_file()
    model = detector_from_checkpoint(load_detector(ck))
    test = _square_frames(6, np.random.default_rng(1))
    ious = []
    for f in test:
        import cv2

        x = torch.from_numpy(cv2.resize(f.rgb, (64, 48), interpolation=cv2.INTER_AREA)).permute(2, 0, 1)[None] / 255.0
        (dets,) = decode(model(x.float()), DetectConfig(), 4, (2.0, 2.0))
        for c in (0, 1):
            best = [d for d in dets if d[0] == c]
            ious.append(box_iou([best[0][1]], f.boxes[c:c + 1])[0, 0] if best else 0.0)
    assert np.median(ious) > 0.5, ious


def test_a_resumed_training_continues_where_it_stopped(tmp_path):
    from texpose.pose.augment import AugmentConfig
    from texpose.pose.detector.train import DetectorTrainer, load_detector

    cfg = DetectorTrainConfig(obj_ids=[3, 7], model=DetectorModelConfig(input_width=64, input_height=48),
                              augment=AugmentConfig(enabled=False), iterations=4, batch_size=2, threads=1)
    frames = _square_frames(4, np.random.default_rng(0))
    full = load_detector(DetectorTrainer(cfg, frames, tmp_path / "a", progress=False).train())
    DetectorTrainer(DetectorTrainConfig(**{**cfg.__dict__, "iterations": 2}), frames, tmp_path / "b",
                    progress=False).train()
    resumed = load_detector(DetectorTrainer(cfg, frames, tmp_path / "b", progress=False).train())
    assert resumed["iteration"] == 4
    for k, v in full["model"].items():
        assert torch.allclose(v.float(), resumed["model"][k].float(), atol=1e-5), k
    with pytest.raises(Exception, match="not a texpose detector"):
        torch.save({"x": 1}, tmp_path / "bad.pt")
        load_detector(tmp_path / "bad.pt")




def test_train_detector_detect_and_predict_round_trip(tiny_bop, trained, tmp_path, capsys):
    """`texpose train-detector` on a BOP dataset with GT, `texpose detect` on its images, and `texpose predict`
    in those boxes (from the file, and with --detector): a pose for the detected object of every image."""
    from texpose.cli import main
    from texpose.data.detections import read_detections
    from texpose.data.results import read_results

    _, pose_ck, _, _ = trained
    rc = main(["train-detector", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(tmp_path / "det"),
               "--scene-frames", "0", "--train-dataset", str(tiny_bop), "--train-split", "test",
               "--input-size", "160x128", "--iterations", "120", "--lr", "2e-3", "--threads", "1", "--quiet"])
    assert rc == 0
    ck = tmp_path / "det" / "checkpoint.pt"
    rc = main(["detect", "--checkpoint", str(ck), "--dataset", str(tiny_bop), "--scene-id", "0",
               "--out", str(tmp_path / "dets.json"), "--eval", "--threads", "1", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and "| **mean** |" in out
    dets = read_detections(tmp_path / "dets.json")
    assert len({d.im_id for d in dets}) >= 14 and all(d.obj_id == 1 and d.time > 0 for d in dets)
    from texpose.data.bop import BopDataset
    from texpose.eval.detections import evaluate_detections

    assert evaluate_detections(dets, BopDataset(tiny_bop))["per_object"][1]["ap50"] > 0.8
    for how in (["--detections", str(tmp_path / "dets.json")], ["--detector", str(ck)]):
        o = tmp_path / how[0].strip("-")
        assert main(["predict", "--checkpoint", str(pose_ck), "--dataset", str(tiny_bop), "--scene-id", "0",
                     "--out", str(o), "--threads", "1", "--quiet", *how]) == 0
        assert {e.im_id for e in read_results(o / "results.csv")} == {d.im_id for d in dets}
    assert (tmp_path / "detector" / "detections.json").is_file()
    # GT boxes without a detector: said to be a benchmark default
    assert main(["predict", "--checkpoint", str(pose_ck), "--dataset", str(tiny_bop), "--scene-id", "0",
                 "--out", str(tmp_path / "gt"), "--threads", "1", "--quiet"]) == 0
    assert "benchmark-only default" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(pose_ck), "--dataset", str(tiny_bop), "--scene-id", "0",
                 "--out", str(tmp_path / "x"), "--detector", str(ck), "--detections", "d.json"]) == 1
    assert "not both" in capsys.readouterr().err
    # bad input: an object the detector does not know, images of another size than camera.json
    assert main(["predict", "--checkpoint", str(pose_ck), "--dataset", str(tiny_bop), "--scene-id", "0",
                 "--out", str(tmp_path / "y"), "--detector", str(ck), "--obj-ids", "4", "--quiet"]) == 1
    assert "the detector knows objects [1], not [4]" in capsys.readouterr().err
    import shutil

    from texpose.data.bop import CameraInfo, write_camera

    other = tmp_path / "other"
    shutil.copytree(tiny_bop, other)
    write_camera(other / "camera.json", CameraInfo(640, 480))
    assert main(["detect", "--checkpoint", str(ck), "--dataset", str(other), "--scene-id", "0",
                 "--out", str(tmp_path / "o.json"), "--quiet"]) == 1
    assert "000000.png: 160 x 120 pixels, the dataset's camera.json says 640 x 480" in capsys.readouterr().err
