"""`texpose selfsup` without a dataset (texpose.pipeline.selfsup_demo): the demo objects, the photos'
camera, the CLI's modes, and a tiny version end to end (its stages, files and report)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from texpose.config import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_demo_objects_the_blob_unchanged_and_a_second_shape(tmp_path):
    from texpose.data.demo_object import write_demo_object, write_demo_objects
    from texpose.data.bop import read_models_info
    from texpose.geometry.mesh import load_mesh

    one = write_demo_object(tmp_path / "one", seed=3)
    two = write_demo_objects(tmp_path / "two", [1, 2], seed=3)
    # object 1 is the bake demo's, byte for byte (its CAD colours from the same generator)
    assert one.cad_path.read_bytes() == two[1].cad_path.read_bytes()
    assert one.gt_path.read_bytes() == two[1].gt_path.read_bytes()
    a, b = load_mesh(two[1].gt_path), load_mesh(two[2].gt_path)
    ext = b.vertices.max(0) - b.vertices.min(0)
    assert len(b.vertices) > 5000 and 100 < ext.max() < 130
    assert not np.allclose(ext, a.vertices.max(0) - a.vertices.min(0))
    info = read_models_info(tmp_path / "two" / "models" / "models_info.json")
    assert set(info) == {1, 2} and abs(info[2].diameter - two[2].diameter) < 1e-6
    # the CAD colours are not the truth
    cad = load_mesh(two[2].cad_path)
    assert np.abs(cad.vertex_colors - b.vertex_colors).mean() > 0.04
    with pytest.raises(ValueError, match="demo objects \\[3\\] unknown"):
        write_demo_objects(tmp_path / "x", [3])


def test_camera_effects_blur_and_noise():
    from texpose.pipeline.selfsup_demo import camera_effects

    img = np.zeros((64, 64, 3), np.uint8)
    img[:, 32:] = 200
    same = camera_effects(img, np.random.default_rng(0), (0.0, 0.0), (0.0, 0.0))
    assert np.array_equal(same, img)
    blurred = camera_effects(img, np.random.default_rng(0), (1.5, 1.5), (0.0, 0.0))
    assert 0 < blurred[10, 31, 0] < 200 and blurred[10, 5, 0] == 0 and blurred[10, 60, 0] == 200
    noisy = camera_effects(img, np.random.default_rng(0), (0.0, 0.0), (0.02, 0.02))
    d = noisy[:, 40:].astype(float) - 200
    assert 3.5 < d.std() < 6.5 and abs(d.mean()) < 0.5


def test_config_checks_and_the_cli_modes(tmp_path):
    from texpose.cli import build_parser
    from texpose.pipeline.cli import run_selfsup_cli
    from texpose.pipeline.selfsup_demo import SelfSupDemoConfig, validate_stages

    assert SelfSupDemoConfig().obj_ids == [1] and SelfSupDemoConfig(objects=2).obj_ids == [1, 2]
    with pytest.raises(ConfigError, match="objects: 1 or 2"):
        SelfSupDemoConfig(objects=3)
    with pytest.raises(ConfigError, match="blur_px"):
        SelfSupDemoConfig(blur_px=(1.0, 0.5))
    cfg = SelfSupDemoConfig()
    validate_stages(cfg)
    with pytest.raises(ConfigError, match="render.occluders"):
        validate_stages(replace(cfg, render=replace(cfg.render, occluders=(3, 1))))
    parse = build_parser().parse_args
    for argv, msg in ((["selfsup", "--obj-ids", "1"], "--obj-ids: options of a dataset run"),
                      (["selfsup", "--scheme", "pseudo"], "the demo runs \\(a\\)-\\(d\\) itself"),
                      (["selfsup", "--dataset", "d", "--scene-id", "2"], "--dataset needs --obj-ids"),
                      (["selfsup", "--dataset", "d", "--scene-id", "2", "--obj-ids", "1", "--train-images", "1",
                        "--test-images", "2", "--out", "o", "--objects", "2"], "--objects is the demo's")):
        with pytest.raises(ConfigError, match=msg):
            run_selfsup_cli(parse(argv))
    p = subprocess.run([sys.executable, "-m", "texpose.cli", "selfsup", "--set", "objects=3"], capture_output=True,
                       text=True, cwd=tmp_path)
    assert p.returncode != 0 and "objects" in p.stderr and "Traceback" not in p.stderr, p.stderr


# tiny sizes: every stage once, in a few minutes on one core
TINY = {"n_train": 4, "n_test": 3, "samples": 2, "distractors": [1, 2], "threads": 1, "progress": False,
        "pose": {"num_synth": 120, "iterations": 40, "batch_size": 16, "augment": {"clutter_images": 4,
                                                                                  "clutter_size": 32}},
        "texture": {"pretrain": {"iters": 20}, "train": {"iters": 30}}, "bake": {"resolution": 128},
        "render": {"frames": 4, "crop": {"size": 64}, "samples": 2}, "finetune": {"iterations": 20},
        "search": {"candidates": 20, "keep": 1, "fine_candidates": 5}}


@pytest.mark.slow
@pytest.mark.blender
def test_selfsup_demo_tiny_end_to_end(tmp_path):
    from texpose.config import from_dict
    from texpose.data.bop import BopDataset
    from texpose.pipeline.selfsup_demo import SelfSupDemoConfig, run_selfsup_demo

    cfg = from_dict(SelfSupDemoConfig, {**TINY, "out": str(tmp_path / "demo")})
    rep = run_selfsup_demo(cfg)
    out = Path(cfg.out)
    # the photos: one BOP scene, the CAD colours in models/, the truth beside them; GT for evaluation
    ds = BopDataset(out / "data")
    scene = ds.scene(0, "test")
    assert scene.image_ids == list(range(7)) and rep["photos"]["train_images"] == {"1": [0, 1, 2, 3]}
    assert (out / "data" / "models_true" / "obj_000001.ply").is_file()
    assert (out / "data" / "models" / "obj_000001.ply").read_bytes() != \
        (out / "data" / "models_true" / "obj_000001.ply").read_bytes()
    # (a)-(d), each evaluated on the test photos, with the per-object metrics beside the means
    d = rep["demo"]
    assert set(d["add_s"]) == {"a", "b", "c", "d"} and all(0 <= v <= 100 for v in d["add_s"].values())
    assert set(d["texture_psnr_vs_true"]) == {"cad", "learned_predicted_poses", "learned_gt_poses"}
    assert all(np.isfinite(v) and v > 5 for v in d["texture_psnr_vs_true"].values()), d
    for k in "abcd":
        m = rep["metrics"][k]["per_object"]["1"]
        assert set(m) == {"add_s_recall", "proj2d_recall", "cm5deg5_recall", "median_re_deg", "median_depth_error"}
    for sub in ("texpose/eval/syn", "texpose/eval/selfsup", "pseudo/eval/selfsup", "true_texture/eval/selfsup",
                "true_texture/loop1/render/obj_000001", "true_texture/loop1/finetune",
                "gt_poses/loop1/texture/obj_000001"):
        assert (out / sub / ".done.json").is_file(), sub
    # one pretraining for every method
    assert len(list((out / "models").glob("pose_model-*"))) == 1
    # (c) rendered the true texture, (b) its learned atlas
    job_c = json.loads((out / "true_texture/loop1/render/obj_000001/bop/job.json").read_text())
    assert job_c["objects"][0]["path"].endswith("models_true/obj_000001.ply")
    for f in ("report.json", "report.html", "texture_vs_truth.png", "recall_add_s.png", "run_info_selfsup_demo.json"):
        assert (out / f).is_file(), f
    # the labels' search ran (the estimator's predictions kept beside), and its effect is scored against the truth
    lab = json.loads((out / "texpose/loop1/labels/.done.json").read_text())["result"]
    assert lab["search"]["per_object"]["1"]["views"] == 4
    assert (out / "texpose/loop1/labels/before_search/obj_000001/poses.csv").is_file()
    # (d) read (b)'s labels (the same stage key) from its own copy
    lab_d = json.loads((out / "pseudo/loop1/labels/.done.json").read_text())["result"]
    assert lab_d["per_object"]["1"]["poses"] == str((out / "pseudo/loop1/labels/obj_000001/poses.csv").resolve())
    assert (out / "pseudo/loop1/labels/obj_000001/poses.csv").read_text() == \
        (out / "texpose/loop1/labels/obj_000001/poses.csv").read_text()
    errs = rep["label_pose_errors"]["1"]
    assert set(errs) == {"predicted", "searched"} and all(e["views"] == 4 for e in errs.values())
    assert all(0 <= e["median_re_deg"] <= 180 for e in errs.values())
    doc = (out / "report.html").read_text()
    assert "texture against the truth" in doc and "(c) upper bound (true texture)" in doc
    assert "labels on the training photos against their truth" in doc
    # a rerun resumes: nothing is rendered or trained again, the same numbers
    again = run_selfsup_demo(cfg)
    assert again["demo"] == rep["demo"] and again["seconds"]["this_call"] < 0.5 * rep["seconds"]["this_call"]
    assert again["seconds"]["b_texpose"] == rep["seconds"]["b_texpose"]  # the time of the call that did the work
    # the same seed, the same numbers: the GT-pose texture learned and baked again from nothing gives the same
    # files and scores to the last bit (on several threads too: tests/texture/test_encoding.py; Blender's renders
    # are byte-identical run to run: tests/render/test_ray.py)
    def made():
        return {f.relative_to(out): f.read_bytes() for f in (out / "gt_poses").rglob("*")
                if f.suffix in (".png", ".ply")}
    files = made()
    assert len(files) >= 2
    shutil.rmtree(out / "gt_poses")
    redo = run_selfsup_demo(cfg)
    assert made() == files and redo["texture"] == rep["texture"] and redo["demo"] == rep["demo"]


def test_texture_scores_rank_the_truth_above_the_cad_and_write_the_figure(tmp_path):
    """The texture score of the demo: a 'learned' model that is the truth itself scores far above the CAD
    colours, one that is the CAD scores as the CAD; the figure has a row per test photo shown."""
    import shutil

    from texpose.data.bop import GTPose, SceneCamera, write_scene_camera, write_scene_gt
    from texpose.data.demo_object import write_demo_objects
    from texpose.data.io import write_image, write_json
    from texpose.geometry.rotations import random_rotations
    from texpose.pipeline.selfsup_demo import DemoData, texture_scores

    o = write_demo_objects(tmp_path / "objects", [1], subdivisions=4)[1]
    root = tmp_path / "data"
    (root / "models").mkdir(parents=True)
    shutil.copy2(o.cad_path, root / "models" / "obj_000001.ply")
    write_json(root / "camera.json", {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 59.5})
    sd = root / "test" / "000000"
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    gts = {}
    for im, R in enumerate(random_rotations(np.random.default_rng(0), 3)):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [0.0, 0.0, 300.0]
        gts[im] = [GTPose(1, T)]
        write_image(sd / "rgb" / f"{im:06d}.png", np.full((120, 160, 3), 90, np.uint8))
    write_scene_gt(sd / "scene_gt.json", gts)
    write_scene_camera(sd / "scene_camera.json", {im: SceneCamera(K) for im in gts})
    data = DemoData(root, {1: o.gt_path}, {1: []}, {1: [0, 1, 2]})
    res = texture_scores(data, {"as_truth": {1: str(o.gt_path)}, "as_cad": {1: str(o.cad_path)}}, tmp_path, 2)
    r = res["per_object"]["1"]
    assert r["as_truth"] > 60 and abs(r["as_cad"] - r["cad"]) < 1e-9 and r["cad"] < 25, r
    assert r["cad_wb"] >= r["cad"] - 1e-9 and res["mean"]["as_truth"] == r["as_truth"]
    assert res["columns"] == ["photo", "cad", "as_truth", "as_cad", "true"]
    from texpose.data.io import read_rgb

    fig = read_rgb(tmp_path / "texture_vs_truth.png")
    assert fig.shape[0] > 2 * 160 and fig.shape[1] > 5 * 160  # 2 rows of 5 crops of 160 px
