"""The self-supervision loop (texpose.pipeline): config parsing, stage caching, the pseudo-pose
refinement, and end-to-end smoke runs of the real loop on LM-O at tiny sizes (1 thread)."""
from __future__ import annotations

import csv
from dataclasses import replace
import importlib
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from texpose.data.results import read_results
from texpose.pipeline import ConfigError, config_from_dict, load_config
from texpose.pipeline.cache import StageRunner

REPO = Path(__file__).resolve().parents[1]
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()

# tiny sizes: the whole loop for one object in about a minute on one core
TINY = {"pose": {"num_synth": 200, "minutes": None, "iterations": 60, "batch_size": 16,
                 "augment": {"clutter_images": 4, "clutter_size": 32}},
        "texture": {"pretrain": {"iters": 20}, "train": {"iters": 30}}, "bake": {"resolution": 128},
        "render": {"frames": 4, "cad_frames": 4, "crop": {"size": 64}, "samples": 2},
        "finetune": {"minutes": None, "iterations": 40, "textured_crops": 32}, "report": {"overlay_frames": 2},
        "pseudo": {"max_evals": 40}, "threads": 1, "progress": False, "eval": {"calibration_min_images": 2},
        "predict": {"boxes": "gt-jitter"}}
TRAIN, TEST = [3, 8, 27, 36], [39, 41, 58, 61]


def _base(tmp_path, **kw):
    return {"dataset": str(LMO), "scene_id": 2, "obj_ids": [9], "train_images": TRAIN, "test_images": TEST,
            "out": str(tmp_path / "out"), **kw}


# ---------------------------------------------------------------- config
def test_config_types_defaults_and_id_files(tmp_path):
    (tmp_path / "train.txt").write_text("3\n8 27,36\n")
    cfg = config_from_dict(_base(tmp_path, train_images="train.txt", obj_ids="9", loops=2), base_dir=tmp_path)
    assert cfg.train_images == [3, 8, 27, 36] and cfg.obj_ids == [9] and cfg.loops == 2
    assert cfg.scheme == "texpose" and cfg.threads == 1 and isinstance(cfg.render.frames, int)
    # YAML, paths relative to the file, a stage key nested and one dotted
    (tmp_path / "c.yaml").write_text(f"dataset: {LMO}\nscene_id: 2\nobj_ids: [9]\ntrain_images: train.txt\n"
                                     "test_images: '39,41'\nout: runs/x\nscheme: pseudo\npose: {minutes: 7.5}\n"
                                     "render.samples: 3\nrender: {backgrounds: bg}\n")
    cfg = load_config(tmp_path / "c.yaml")
    assert cfg.out == str(tmp_path / "runs" / "x") and cfg.test_images == [39, 41] and cfg.scheme == "pseudo"
    assert cfg.pose.minutes == 7.5 and cfg.render.samples == 3 and cfg.render.backgrounds == str(tmp_path / "bg")
    # only the given keys of a stage change; the loop's presets of the others stay
    assert cfg.pose.num_synth == 3000 and cfg.pose.model.patch_pnp and cfg.render.crop.size == 128
    assert cfg.pose.iterations == 6000 and cfg.render.frames == 0 and cfg.finetune.textured_crops == 3000
    # --set on top of the file, dotted
    cfg = load_config(tmp_path / "c.yaml", {"render": {"samples": 64}, "texture": {"train": {"iters": 9}}})
    assert cfg.render.samples == 64 and cfg.texture.train.iters == 9 and cfg.texture.pretrain.iters == 600


def test_every_default_is_declared_once():
    """The loop's stage configs are the stages' own: a default the loop does not preset is the stage's."""
    from texpose.bake.bake import BakeConfig
    from texpose.pipeline.config import SelfSupConfig
    from texpose.pose.config import PoseTrainConfig, pose_recipe
    from texpose.render.spec import PoseSource, RenderSettings
    from texpose.texture.config import TextureConfig

    cfg = SelfSupConfig(dataset="d", scene_id=2, obj_ids=[9], train_images=[1], test_images=[2], out="o")
    # the loop's estimator is train-pose's CPU recipe (its clutter backgrounds), the rest the stage's defaults
    assert cfg.pose.lr == PoseTrainConfig().lr and cfg.pose.augment == pose_recipe("cpu").augment
    assert cfg.texture.train.lambda_adv == TextureConfig().lambda_adv
    assert cfg.render.adaptive_threshold == RenderSettings().adaptive_threshold
    assert cfg.render.rot_deg == PoseSource().rot_deg and cfg.bake.padding == BakeConfig().padding
    assert cfg.render.settings() == RenderSettings(coords=False)  # the loop's renders write no xyz maps


def test_resolved_config_carries_the_run_settings(tmp_path):
    cfg = config_from_dict(_base(tmp_path, seed=5, device="cpu", threads=2, obj_ids=[1, 9])).resolved()
    assert cfg.pose.seed == 5 and cfg.pose.obj_ids == [1, 9] and cfg.pose.model.num_objects == 2
    assert cfg.pose.threads == 2 and cfg.render.threads == 2
    assert cfg.texture.pretrain.seed == cfg.texture.train.seed == 5
    ft = cfg.finetune_pose("ck.pt")
    assert ft.fine_tune and ft.lr == 1e-4 and ft.init_checkpoint == "ck.pt"
    # iterations, no clock; no CAD crops, and crops of the baked models when given (one per object)
    assert (ft.minutes, ft.iterations, ft.num_synth, ft.textured_models) == (None, 2000, 0, [])
    assert (cfg.pose.minutes, cfg.pose.iterations) == (None, 6000)
    ft = cfg.finetune_pose("ck.pt", ["a.ply", "b.ply"])
    assert ft.textured_models == ["a.ply", "b.ply"] and ft.num_textured == 3000
    with_cad = replace(cfg, finetune=replace(cfg.finetune, synth_crops=None)).finetune_pose("ck.pt")
    assert with_cad.num_synth == cfg.pose.num_synth == 3000
    # a learned texture partly unlit when asked; the CAD colours of scheme cad always lit as in pretraining
    em = replace(cfg, finetune=replace(cfg.finetune, textured_emission=(0.5, 1.0)))
    assert em.finetune_pose("ck.pt", ["a.ply", "b.ply"]).textured_emission == (0.5, 1.0)
    assert em.finetune_pose("ck.pt", ["a.ply", "b.ply"], learned=False).textured_emission == (0.0, 0.0)
    assert ft.batch_size == cfg.pose.batch_size and ft.views == cfg.pose.views == "upper"


def test_cli_set_takes_dotted_keys_and_rejects_bad_ones(tmp_path, capsys):
    from texpose.cli import main

    base = ["selfsup", "--dataset", str(LMO), "--scene-id", "2", "--obj-ids", "9", "--train-images", "3",
            "--test-images", "8", "--out", str(tmp_path / "o"), "--quiet"]
    for sets, msg in ((["render.samplez=3"], "unknown key(s) render.samplez; valid keys of render: ["),
                      (["pose.samples=3"], "pose.samples (samples is a key of detect.scenes.render, "
                                          "pose.scenes.render, render: detect.scenes.render.samples, "
                                          "pose.scenes.render.samples, render.samples)"),
                      (["predict.boxes=gt-jitter"], "use the dedicated flags"),

                      (["render.samples=many"], "render.samples: expected an integer (got 'many')"),
                      (["pose.seed=3"], "pose.seed: set by the run's top-level seed"),
                      (["render_samples=3"], "render_samples is now render.samples"),
                      (["seed=3"], "use the dedicated flags"), (["render.samples"], "expected KEY=VALUE")):
        assert main(base + [x for s in sets for x in ("--set", s)]) == 1, sets
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (sets, err)
    p = tmp_path / "c.yaml"
    p.write_text(f"dataset: {LMO}\nscene_id: 2\nobj_ids: [9]\ntrain_images: [3]\ntest_images: [8]\nout: o\n")
    assert main(["run", str(p), "--set", "texture.train.iterz=3"]) == 1
    err = capsys.readouterr().err
    assert str(p) in err and "texture.train.iterz" in err and "valid keys of texture.train" in err


@pytest.mark.parametrize("patch, msg", [
    ({"renderz": 5}, r"unknown key\(s\) renderz; valid keys of the top level"),
    ({"render": {"frames": "many"}}, "render.frames: expected an integer"),
    ({"texture": {"train": {"use_adv": 1}}}, "texture.train.use_adv: expected true or false"),
    ({"scheme": "magic"}, "scheme: 'magic' not in"),
    ({"test_images": [3, 99]}, r"overlap: \[3\]"),
    ({"pose": {"depth_mm": [1, 2, 3]}}, r"pose.depth_mm: expected a \[lo, hi\] pair"),
    ({"render": {"occluders": [0.5, 2]}}, r"render.occluders: expected a \[lo, hi\] pair of integers"),
    ({"render": {"occluders": [3, 1]}}, r"render.occluders: need 0 <= lo <= hi <= 8"),
    ({"render": {"emission": [0.5, 1.5]}}, r"render.emission: need 0 <= lo <= hi <= 1"),
    ({"render": {"denoise": "magic"}}, r"render.denoise: 'magic' not in"),
    ({"render": {"crop": {"size": 2}}}, r"render.crop.size: must be >= 4"),
    ({"pose": {"model": {"input_size": 70}}}, r"pose.model: input_size must be a multiple of 32"),
    ({"pose": {"model": {"backbone": "vgg"}}}, r"pose.model: backbone must be one of \('resnet', 'efficientnet-lite0'\)"),
    ({"predict": {"pose_mode": "head"}, "pose": {"model": {"patch_pnp": False}}}, "needs pose.model.patch_pnp"),
    ({"render": {"threads": 3}}, "render.threads: set by the run's top-level threads"),
    ({"pose": {"model": {"num_objects": 3}}}, "pose.model.num_objects: one head per object of pose_objects"),
    ({"texture_iters": 5}, "texture_iters is now texture.train.iters"),
    ({"finetune": {"textured_crops": 0}}, "finetune.textured_crops and render.frames are both 0"),
    ({"scheme": "cad", "finetune": {"textured_crops": 0}, "render": {"frames": 5}}, "scheme cad: fine-tunes on"),
    ({"finetune": {"synth_crops": -1}}, "finetune.synth_crops: must be >= 0"),
    ({"bake": {"resolution": 100000}}, r"bake.resolution: 100000 is outside 16 \.\. 16384 texels"),
    ({"pose": {"textured_models": ["a.ply"]}}, "pose.textured_models: stage .5. fine-tunes on the baked models"),
])
def test_config_errors_name_the_file_and_key(tmp_path, patch, msg):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({**_base(tmp_path), **patch}))
    with pytest.raises(ConfigError, match=msg) as e:
        load_config(p)
    assert str(p) in str(e.value)


def test_config_missing_keys_and_bad_files(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("dataset: x\nscene_id: 2\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: missing required key\(s\) \['obj_ids'"):
        load_config(p)
    p.write_text("dataset: [unclosed\n")
    with pytest.raises(ConfigError, match="c.yaml: malformed YAML"):
        load_config(p)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")
    (tmp_path / "c.toml").write_text("")
    with pytest.raises(ConfigError, match="must be .json, .yaml or .yml"):
        load_config(tmp_path / "c.toml")


def test_cli_run_bad_config_is_a_clear_error(tmp_path, capsys):
    from texpose.cli import main

    p = tmp_path / "bad.yaml"
    p.write_text(f"dataset: {LMO}\nscene_id: 2\nobj_ids: [9]\ntrain_images: [3]\ntest_images: [8]\nout: o\n"
                 "texture_iterz: 3\n")
    assert main(["run", str(p)]) == 1
    err = capsys.readouterr().err
    assert "texpose run: error:" in err and str(p) in err and "texture_iterz" in err


def test_boxes_default_to_the_detector_and_gt_boxes_are_named(tmp_path):
    from texpose.config import ConfigError

    cfg = config_from_dict(_base(tmp_path)).resolved()
    assert cfg.predict.boxes == "detector" and cfg.detector is None
    assert cfg.detect.obj_ids == [9] and cfg.detect.model.num_classes == 1 and cfg.detect.seed == cfg.seed
    cfg = config_from_dict(_base(tmp_path, pose_objects=[1, 9])).resolved()
    assert cfg.detect.obj_ids == [1, 9] and cfg.detect.model.num_classes == 2
    with pytest.raises(ConfigError, match="predict.boxes: 'gt' not in detector, gt-jitter"):
        config_from_dict(_base(tmp_path, predict={"boxes": "gt"}))
    with pytest.raises(ConfigError, match="detect.seed: set by the run's top-level seed"):
        config_from_dict(_base(tmp_path, detect={"seed": 3}))


def test_cli_rejects_images_not_in_the_scene(tmp_path, capsys):
    from texpose.cli import main

    rc = main(["selfsup", "--dataset", str(LMO), "--scene-id", "2", "--obj-ids", "9", "--train-images", "3,17",
               "--test-images", "8", "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 1 and "train_images [17] are not images of scene 2" in capsys.readouterr().err


# ---------------------------------------------------------------- caching
def test_stage_skipped_when_current_rerun_when_changed_resumed_when_killed(tmp_path):
    calls = []

    def work(d: Path, tag="a"):
        calls.append(tag)
        (d / "partial.txt").write_text("kept" if not (d / "partial.txt").exists() else "resumed")
        return {"value": tag}

    r = StageRunner(tmp_path)
    assert r.run("s1", {"x": 1}, work) == {"value": "a"}
    assert StageRunner(tmp_path).run("s1", {"x": 1}, lambda d: work(d, "b")) == {"value": "a"}  # skipped
    assert calls == ["a"]
    t = json.loads((tmp_path / "timings.json").read_text())["s1"]
    assert t["last_run"] == "skipped" and t["runs"] == 1
    # config changed: the folder is wiped and the stage re-run
    r2 = StageRunner(tmp_path)
    assert r2.run("s1", {"x": 2}, lambda d: work(d, "c")) == {"value": "c"}
    assert (tmp_path / "s1" / "partial.txt").read_text() == "kept" and r2.ran == ["s1"]
    # a killed run (started, no done marker) resumes in the same folder
    (tmp_path / "s1" / ".done.json").unlink()
    assert StageRunner(tmp_path).run("s1", {"x": 2}, lambda d: work(d, "d")) == {"value": "d"}
    assert (tmp_path / "s1" / "partial.txt").read_text() == "resumed"
    assert json.loads((tmp_path / "timings.json").read_text())["s1"]["resumed"] is True
    # a failing stage leaves no done marker
    with pytest.raises(RuntimeError):
        StageRunner(tmp_path).run("s2", {}, lambda d: (_ for _ in ()).throw(RuntimeError("boom")))
    assert not (tmp_path / "s2" / ".done.json").exists()


# ---------------------------------------------------------------- pseudo-pose refinement
def test_render_and_compare_refinement_recovers_a_perturbed_pose():
    from texpose.data.bop import BopDataset
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.geometry.rotations import perturb_pose, rotation_error_deg
    from texpose.pipeline.refine import RefineConfig, refine_pose

    ds = BopDataset(LMO)
    scene = ds.scene(2)
    g = next(x for x in scene.gt[3] if x.obj_id == 9)
    K = scene.camera(3).cam_K
    caster = MeshRaycaster(load_mesh(ds.model_path(9)))
    mask = caster.render(g.T_m2c, K, 480, 640, with_color=False).hit
    T0 = perturb_pose(g.T_m2c, np.random.default_rng(0), rot_deg=4.0, lateral_mm=6.0, depth_frac=0.05, exact=True)
    T, iou0, iou1 = refine_pose(caster, T0, K, mask, RefineConfig(max_evals=200))
    assert iou1 > iou0 + 0.05 and iou1 > 0.85, (iou0, iou1)
    assert np.linalg.norm(T[:3, 3] - g.T_m2c[:3, 3]) < 0.6 * np.linalg.norm(T0[:3, 3] - g.T_m2c[:3, 3])
    assert rotation_error_deg(T[:3, :3][None], g.T_m2c[:3, :3][None])[0] < 6.0


def test_pretraining_render_job_shows_the_cad_model_at_random_views(tmp_path):
    """Stage (1)'s Blender job: the CAD model with its own colours, random upper-hemisphere views
    at the configured distances, zoomed crops as the loop's renders; valid without Blender."""
    from texpose.data.bop import BopDataset
    from texpose.pipeline.stages import cad_render_job

    cfg = config_from_dict(_base(tmp_path, render={"cad_frames": 7}, pose={"depth_mm": [600, 900]}))
    ds = BopDataset(LMO)
    job = cad_render_job(cfg, ds, 9, tmp_path / "r").validate()
    assert job.num_frames == 7 and len(job.objects) == 1
    obj = job.objects[0]
    assert Path(obj.path) == ds.model_path(9) and obj.material.kind == "mesh" and obj.units == "mm"
    assert job.pose.kind == "random" and job.pose.random.distance_mm == (600.0, 900.0)
    assert job.pose.random.elevation_deg[0] == -10.0
    assert job.crop.enabled and job.crop.size == cfg.render.crop.size and job.recipe.name == cfg.render.recipe
    assert job.recipe.params == {"occluders": [0, 2]}  # LM-O-like occlusion, as the loop's own renders
    assert obj.material.emission == (0.0, 0.0)  # CAD colours are albedos: lit only
    # the loop's defaults: the Patch-PnP head and the hybrid pose
    assert cfg.predict.pose_mode == "hybrid" and cfg.pose.model.patch_pnp


def test_textured_render_job_shows_the_baked_texture_partly_unlit(tmp_path):
    """Stage (4)'s job: the baked model's texture holds the real shading, so part of it is shown
    as radiance (``render.emission``); poses matched to the labels."""
    from texpose.data.bop import BopDataset
    from texpose.pipeline.stages import render_job

    sc = Path(LMO) / "test" / "000002"
    cfg = config_from_dict(_base(tmp_path, render={"emission": [0.7, 0.9]}))
    job = render_job(cfg, BopDataset(LMO), 9, str(Path(LMO) / "models" / "obj_000009.ply"), None, 1,
                     tmp_path / "r")
    obj = job.objects[0]
    assert obj.material.kind == "texture" and obj.material.emission == (0.7, 0.9)
    assert job.pose.kind == "match" and Path(job.pose.scene_camera) == sc / "scene_camera.json"
    assert config_from_dict(_base(tmp_path)).render.emission == (0.5, 1.0)


# ---------------------------------------------------------------- end to end (real loop, tiny sizes)
def _check_outputs(out: Path, n_test_instances: int):
    m = json.loads((out / "metrics.json").read_text())
    for tag in ("syn", "selfsup"):
        po = m[tag]["per_object"]["9"]
        assert po["n"] == n_test_instances
        for k in ("add_s_recall", "proj2d_recall", "cm5deg5_recall"):
            assert 0.0 <= po[k] <= 1.0 and 0.0 <= m[tag]["mean"][k] <= 1.0
    for k in ("add_s_recall", "proj2d_recall", "cm5deg5_recall"):
        assert m["gain"]["mean"][k] == pytest.approx(m["selfsup"]["mean"][k] - m["syn"]["mean"][k])
        assert k in m["gain"]["per_object"]["9"]
    for name in ("results_syn.csv", "results_selfsup.csv"):
        rows = list(csv.reader((out / name).open()))
        assert rows[0] == ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
        assert all(len(r) == 7 and int(r[0]) == 2 and int(r[1]) in TEST and int(r[2]) == 9 for r in rows[1:])
    # the label-free depth calibration (default): each model with its factor, fitted on the train images
    cal = m["calibrated"]
    for tag in ("syn", "selfsup"):
        factor = cal["calibration"][tag]["objects"]["9"]
        assert 0.5 < factor["scale"] < 2.0 and factor["n"] == len(TRAIN)
        raw, scaled = m[tag]["per_object"]["9"], cal[tag]["per_object"]["9"]
        # moved along the rays only: the rotation and the projected centre are the same
        assert scaled["median_re_deg"] == raw["median_re_deg"]
        assert scaled["median_z_ratio"] == pytest.approx(raw["median_z_ratio"] * factor["scale"], rel=1e-6)
        a, b = read_results(out / f"results_{tag}.csv"), read_results(out / f"results_{tag}_calibrated.csv")
        assert [e.im_id for e in a] == [e.im_id for e in b]
        np.testing.assert_allclose([e.T_m2c[:3, 3] * factor["scale"] for e in a], [e.T_m2c[:3, 3] for e in b])
    assert cal["gain"]["mean"]["add_s_recall"] == pytest.approx(
        cal["selfsup"]["mean"]["add_s_recall"] - m["syn"]["mean"]["add_s_recall"])
    assert (out / "recall_add_s.png").stat().st_size > 1000
    assert (out / "overlays" / "grid_before_after.png").is_file()
    # report.html: the metric table, the figures and the last loop's textured model, inside OUT
    doc = (out / "report.html").read_text()
    assert "<th>before</th><th>after</th><th>gain</th>" in doc and 'src="recall_add_s.png"' in doc
    if m["scheme"] not in ("pseudo", "cad"):  # no texture learned
        glb = re.search(r'<model-viewer src="(report_models/obj_\d{6}\.glb)"', doc).group(1)
        assert (out / glb).is_file()
    t = json.loads((out / "timings.json").read_text())
    assert all(v["wall_s"] >= 0 for v in t.values())
    return m, t


def _on_own_renders(out: Path, stage: str) -> dict:
    """The model of ``stage`` evaluated on the loop's renders of the baked duck (their exact labels)."""
    from texpose.data.bop import BopDataset
    from texpose.eval.evaluate import EvalConfig, evaluate
    from texpose.pose.predict import predict_dataset

    ds = BopDataset(out / "loop1" / "render" / "obj_000009" / "bop")
    res = predict_dataset(out / stage / "checkpoint.pt", ds, [0], out / "probe" / stage.replace("/", "_"),
                          "train_pbr", mode="hybrid", progress=False)
    rep = evaluate(ds, read_results(res), EvalConfig(split="train_pbr", models_dir=str(LMO / "models")))
    assert rep.per_object[9]["n_found"] == TINY["render"]["frames"]
    return rep.per_object[9]


def _loss_on_own_renders(out: Path, stage: str) -> float:
    """The training loss (mask, xyz, Patch-PnP terms) of the model of ``stage`` on fixed crops of the
    loop's renders of the baked duck."""
    import torch

    from texpose.data.bop import BopDataset
    from texpose.pose.bop_source import bop_crops
    from texpose.pose.config import PoseTrainConfig
    from texpose.pose.run import load_objects
    from texpose.pose.train import batch_tensors, load_checkpoint, model_from_checkpoint, pose_losses

    objs, casters = load_objects(BopDataset(LMO), [9])
    ds = BopDataset(out / "loop1" / "render" / "obj_000009" / "bop")
    bank = bop_crops(ds, ds.scene_ids("train_pbr"), objs, casters, 64, np.random.default_rng(123), "train_pbr", 4,
                     progress=False)
    ck = load_checkpoint(out / stage / "checkpoint.pt")
    model, objects = model_from_checkpoint(ck)
    b = batch_tensors(bank, np.arange(len(bank)), "cpu")
    cfg = PoseTrainConfig(obj_ids=[9], model=model.cfg)
    with torch.no_grad():
        return float(pose_losses(model(b["img"], b["obj_index"]), b, cfg, objects)["total"])


@pytest.fixture(scope="module")
def texpose_run(tmp_path_factory):
    from texpose.pipeline import run_selfsup

    tmp = tmp_path_factory.mktemp("selfsup")
    cfg_path = tmp / "selfsup.yaml"
    import yaml

    cfg_path.write_text(yaml.safe_dump({**_base(tmp), **TINY}))
    summary = run_selfsup(load_config(cfg_path))
    return cfg_path, Path(load_config(cfg_path).out), summary


@pytest.mark.slow
@pytest.mark.blender
def test_selfsup_end_to_end_tiny_then_every_stage_skipped(texpose_run, capsys, monkeypatch):
    from texpose.cli import main

    cfg_path, out, summary = texpose_run
    stages = ["cad_render/obj_000009", "pretrain", "loop1/labels", "loop1/texture/obj_000009",
              "loop1/render/obj_000009", "loop1/finetune",
              "eval/syn", "eval/selfsup", "report"]
    assert summary["ran"] == stages and summary["skipped"] == []
    m, t = _check_outputs(out, n_test_instances=4)
    assert set(t) == set(stages)
    # the loop improved what it can at these sizes: the learned texture is closer to the photos than the
    # CAD colours (measured 16.0 vs 13.9 dB), and fine-tuning learned its renders of it: the training loss
    # on crops of them fell by a fifth (seeded: 0.891 -> 0.719, the mask term 0.218 -> 0.078); the mean
    # translation error over the 4 renders is too noisy at 40 iterations to test (45.7 -> 52.9 mm, once
    # 44.8 -> 28.2 mm with other ray-cast crops); every render still gets a pose
    tex = m["loops_detail"][0]["texture"]["9"]
    assert tex["baked"] > tex["cad"] + 1.0, tex
    for ck in ("pretrain", "loop1/finetune"):
        _on_own_renders(out, ck)
    loss = {tag: _loss_on_own_renders(out, ck) for tag, ck in (("pre", "pretrain"), ("ft", "loop1/finetune"))}
    assert loss["ft"] < 0.9 * loss["pre"], loss
    # run_info records the resolved tree: the stage configs carry the run's settings
    info = json.loads((out / "run_info_selfsup.json").read_text())["config"]
    assert info["pose"]["seed"] == 0 and info["pose"]["obj_ids"] == [9] and info["render"]["threads"] == 1
    assert info["render"]["frames"] == TINY["render"]["frames"] and info["texture"]["train"]["progress"] is False
    assert m["scheme"] == "texpose" and m["loops_detail"][0]["labels"].startswith("predicted")
    # the stages wrote what the next one read: textured model, N' renders with exact labels
    assert (out / "loop1" / "texture" / "obj_000009" / "obj_000009.ply").is_file()
    rgb = sorted((out / "loop1" / "render" / "obj_000009" / "bop" / "train_pbr" / "000000" / "rgb").glob("*.png"))
    assert len(rgb) == TINY["render"]["frames"]
    # (5) trained on ray-cast crops of the baked model (as many as asked, labelled as the CAD crops) and the renders
    from texpose.pose.bank import CropBank
    from texpose.pose.train import load_checkpoint

    baked = str(out / "loop1" / "texture" / "obj_000009" / "obj_000009.ply")
    ft_cfg = load_checkpoint(out / "loop1" / "finetune" / "checkpoint.pt")["config"]
    assert ft_cfg["textured_models"] == [baked] and ft_cfg["num_textured"] == 32 and ft_cfg["num_synth"] == 0
    assert ft_cfg["textured_emission"] == [0.0, 0.0]  # measured: lit as the CAD crops are (finetune.textured_emission)
    (crops,) = (out / "loop1" / "finetune").glob("textured_crops_*.npz")
    assert len(CropBank.load(crops)) == 32
    for st in stages:  # run info next to every stage's outputs
        assert list((out / st).glob("run_info_*.json")), st
    # labels: predictions only (the CSV holds train images only)
    lab = out / "loop1" / "labels" / "obj_000009" / "poses.csv"
    assert {int(r[1]) for r in list(csv.reader(lab.open()))[1:]} <= set(TRAIN)
    # a second run (through `texpose run`) skips every stage
    assert main(["run", str(cfg_path), "--quiet"]) == 0
    o = capsys.readouterr().out
    assert "stages run none" in o, o
    t2 = json.loads((out / "timings.json").read_text())
    assert all(v["last_run"] == "skipped" for v in t2.values())
    # changing a late stage's config re-runs only it and what depends on it
    from texpose.pipeline import run_selfsup

    cfg = load_config(cfg_path)
    cfg.report.overlay_frames = 1
    s = run_selfsup(cfg)
    assert s["ran"] == ["report"]
    # a change in what evaluate() reports re-runs the evaluations, not the loop
    ev_mod = importlib.import_module("texpose.eval.evaluate")  # texpose.eval.evaluate is also a function
    monkeypatch.setattr(ev_mod, "METRICS_VERSION", ev_mod.METRICS_VERSION + 1)
    assert run_selfsup(cfg)["ran"] == ["eval/syn", "eval/selfsup", "report"]
    # mixing the pretraining CAD renders into fine-tuning re-runs it on both sets of chunks
    cfg.finetune.cad_renders = True
    s = run_selfsup(cfg)
    assert s["ran"] == ["loop1/finetune", "eval/selfsup", "report"]
    linked = sorted((out / "loop1" / "finetune" / "data" / "train_pbr").iterdir())
    assert [p.resolve() for p in linked] == [(out / "loop1" / "render" / "obj_000009" / "bop" / "train_pbr" /
                                              "000000").resolve(),
                                             (out / "cad_render" / "obj_000009" / "bop" / "train_pbr" /
                                              "000000").resolve()]


@pytest.mark.slow
@pytest.mark.blender
def test_selfsup_objects_as_ray_tasks_write_what_one_run_per_object_writes(texpose_run, tmp_path, monkeypatch):
    """texpose selfsup --executor ray: a Ray task per object (a local 127.0.0.1 instance); each object's
    folder holds what a run of that object alone writes (the module's run of the duck, same config)."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is installed by make test")
    from texpose.pipeline.scale import run_per_object_ray

    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    cfg = config_from_dict({**_base(tmp_path, obj_ids=[9, 5]), **TINY})
    res = run_per_object_ray(cfg)
    assert sorted(res) == [5, 9]
    # the same files as the duck's run alone; its numbers are not compared: this process's earlier tests
    # leave state that moves an in-process run's fine-tuned model (fresh processes agree, measured)
    _, alone, _ = texpose_run
    both = tmp_path / "out" / "obj_000009"

    def stages_and_files(d: Path) -> tuple[set[str], set[str]]:  # the stages done; the files at the top
        return ({str(p.parent.relative_to(d)) for p in d.rglob(".done.json")},
                {p.name for p in d.iterdir() if p.is_file()})
    assert stages_and_files(both) == stages_and_files(alone)
    m_alone, m_both = (json.loads((d / "metrics.json").read_text()) for d in (alone, both))
    for k in ("syn", "selfsup"):
        assert m_both[k]["per_object"].keys() == m_alone[k]["per_object"].keys() == {"9"}, k
    for tag in ("syn", "selfsup"):
        a, b = (read_results(d / f"results_{tag}.csv") for d in (alone, both))
        assert [(e.im_id, e.obj_id) for e in a] == [(e.im_id, e.obj_id) for e in b]
    assert (tmp_path / "out" / "obj_000005" / "report.html").is_file()
    assert json.loads((tmp_path / "out" / "objects.json").read_text())["executor"] == "ray"


@pytest.mark.slow
def test_selfsup_pseudo_scheme_tiny_two_loops(texpose_run, tmp_path):
    from texpose.pipeline import run_selfsup
    from texpose.pose.train import load_checkpoint

    _, out0, _ = texpose_run
    cfg = config_from_dict(_base(tmp_path, scheme="pseudo", pose_model=str(out0 / "pretrain" / "checkpoint.pt"),
                                 loops=2, **TINY))
    s = run_selfsup(cfg)
    assert s["ran"] == ["pretrain", "loop1/labels", "loop1/pseudo", "loop1/finetune", "loop2/labels",
                        "loop2/pseudo", "loop2/finetune", "eval/syn", "eval/selfsup", "eval/loop1", "report"]
    # loop 2 starts from loop 1's fine-tuned model; the final model is loop 2's
    out = Path(cfg.out)
    ck2 = load_checkpoint(out / "loop2" / "finetune" / "checkpoint.pt")
    assert ck2["config"]["init_checkpoint"] == str(out / "loop1" / "finetune" / "checkpoint.pt")
    assert json.loads((out / "metrics.json").read_text())["checkpoints"]["selfsup"] == \
        str(out / "loop2" / "finetune" / "checkpoint.pt")
    m, _ = _check_outputs(Path(cfg.out), n_test_instances=4)
    assert m["scheme"] == "pseudo"
    # each loop's model evaluated: loop 1 from its own checkpoint, the last one is "selfsup"
    assert [r["loop"] for r in m["per_loop"]] == [1, 2] and m["per_loop"][1]["mean"] == m["selfsup"]["mean"]
    ev1 = json.loads((out / "eval" / "loop1" / ".done.json").read_text())["result"]
    assert m["per_loop"][0]["mean"] == ev1["metrics"]["mean"]
    assert "per_loop_curves" not in m
    from texpose.data import read_results

    assert read_results(ev1["results"])[0].obj_id == 9
    ref = m["loops_detail"][0]["refine"]["9"]
    assert ref["iou_after"] >= ref["iou_before"]
    # the same pretrained model as the texpose run: identical synthetic-only results
    poses = lambda p: [r[:6] for r in csv.reader(p.open())]  # noqa: E731 (column 7 is the run time)
    assert poses(Path(cfg.out) / "results_syn.csv") == poses(out0 / "results_syn.csv")
    # the pseudo-labelled real crops: scene_gt of the pseudo poses, predicted masks
    sd = Path(cfg.out) / "loop1" / "finetune" / "data" / "pseudo" / "000002"
    assert sorted(int(k) for k in json.loads((sd / "scene_gt.json").read_text())) == sorted(TRAIN)


@pytest.mark.slow
def test_selfsup_cad_scheme_fine_tunes_alike_on_crops_of_the_cad_model(texpose_run, tmp_path):
    """scheme cad, the control of (b): no labels, no texture; the same fine-tuning on crops of the CAD model."""
    from texpose.pipeline import run_selfsup
    from texpose.pose.train import load_checkpoint

    _, out0, _ = texpose_run
    cfg = config_from_dict(_base(tmp_path, scheme="cad", pose_model=str(out0 / "pretrain" / "checkpoint.pt"),
                                 **TINY))
    s = run_selfsup(cfg)
    assert s["ran"] == ["pretrain", "loop1/finetune", "eval/syn", "eval/selfsup", "report"]
    out = Path(cfg.out)
    ft = load_checkpoint(out / "loop1" / "finetune" / "checkpoint.pt")["config"]
    ft0 = load_checkpoint(out0 / "loop1" / "finetune" / "checkpoint.pt")["config"]
    assert ft["textured_models"] == [str(LMO / "models" / "obj_000009.ply")]
    assert ft["textured_emission"] == [0.0, 0.0]  # the CAD colours lit as in pretraining, whatever the setting
    # everything else of the fine-tuning is (b)'s
    own = ("textured_models", "textured_emission", "init_checkpoint")
    assert {k: v for k, v in ft.items() if k not in own} == {k: v for k, v in ft0.items() if k not in own}
    m, _ = _check_outputs(out, n_test_instances=4)
    assert m["scheme"] == "cad" and m["loops_detail"][0]["labels"].startswith("none")


@pytest.mark.slow
def test_pose_modes_benchmark_repredicts_the_runs_own_results(texpose_run, tmp_path, capsys, load_script):
    """benchmarks/pose_modes.py on the tiny run: its hybrid predictions are the run's results (a) and
    (b), its recall the run's, and "fused" only moves the hybrid along its ray to sqrt(z_hybrid z_pnp)."""
    pm = load_script("benchmarks/pose_modes.py")
    _, out, _ = texpose_run
    rows = pm.run_rows(out, tmp_path)
    assert {(r["method"], r["mode"]) for r in rows} == {(t, m) for t in ("(a)", "(b)") for m in pm.MODES}
    m = json.loads((out / "metrics.json").read_text())
    for tag, name in (("(a)", "syn"), ("(b)", "selfsup")):
        mine = {r["mode"]: r for r in rows if r["method"] == tag}
        assert mine["hybrid"]["add_s"] == m[name]["per_object"]["9"]["add_s_recall"]
        assert all(r["n"] == 4 and 0 <= r["depth_error"] < np.inf for r in mine.values()), mine
        hyb = read_results(tmp_path / tag / "hybrid" / "results.csv")
        run_poses = read_results(out / f"results_{name}.csv")
        np.testing.assert_allclose([e.T_m2c for e in hyb], [e.T_m2c for e in run_poses], atol=1e-6)
        pnp = {e.im_id: e for e in read_results(tmp_path / tag / "pnp" / "results.csv")}
        for e in hyb:
            f = pm.fuse(e, pnp[e.im_id])
            np.testing.assert_allclose(f.T_m2c[:3, :3], e.T_m2c[:3, :3])
            np.testing.assert_allclose(f.T_m2c[:2, 3] / f.T_m2c[2, 3], e.T_m2c[:2, 3] / e.T_m2c[2, 3])
            assert f.T_m2c[2, 3] == pytest.approx(np.sqrt(e.T_m2c[2, 3] * pnp[e.im_id].T_m2c[2, 3]))
    assert pm.main([str(out), "--threads", "1"]) == 0
    o = capsys.readouterr().out
    assert "| mean of 1 | | (a) |" in o and "| ratio to hybrid | | (b) |" in o
    with pytest.raises(SystemExit, match="no checkpoint"):
        pm.checkpoints(tmp_path, {"loops": 1})


TINY_DETECT = {"scenes": {"frames": 2, "objects_per_frame": 3, "recipe": "plain", "occluders": [0, 0],
                          "render": {"samples": 2}},
               "iterations": 3, "batch_size": 2, "model": {"input_width": 160, "input_height": 128}}


@pytest.mark.blender
def test_stage_0_trains_a_shared_detector_and_every_later_stage_crops_its_boxes(tmp_path, monkeypatch):
    from texpose.pipeline import stages as S
    from texpose.pipeline.loop import open_run

    def cfg(out):
        return config_from_dict(_base(tmp_path, out=str(tmp_path / out), threads=1, progress=False,
                                      models_dir=str(tmp_path / "models"), detect=TINY_DETECT,
                                      predict={"detect": {"min_score": 0.0}}))
    run = open_run(cfg("a"))
    det = S.detector(run)
    bx = S.boxes(run, det)
    recs = json.loads(Path(bx.result["detections"]).read_text())
    # min_score 0: the best peak of each image, one box of the run's object per image (top_k 1)
    assert sorted(r["image_id"] for r in recs) == sorted(TRAIN + TEST)
    assert all(r["scene_id"] == 2 and r["category_id"] == 9 and len(r["bbox"]) == 4 and r["time"] > 0 for r in recs)
    assert bx.result["source"].startswith("detector ")
    # the detector was trained on renders in models_dir (no real image), where a second run finds it
    assert Path(det.result["checkpoint"]).parent.parent == tmp_path / "models"
    run2 = open_run(cfg("b"))
    assert S.detector(run2).result == det.result and run2.models.ran == []
    # the labels and the evaluation predict in these boxes, not the GT's
    seen = {}

    def fake_predict(checkpoint, ds, scenes, out, split, dets, ims, *a, **k):
        seen["dets"], seen["ims"] = dets, ims
        return Path(out) / "results.csv"

    monkeypatch.setattr("texpose.pose.predict.predict_dataset", fake_predict)
    S.predict(run.cfg, run.ds, "ck.pt", TEST, bx.result, tmp_path / "p")
    assert seen["ims"] == TEST and len(seen["dets"]) == len(recs) and seen["dets"][0].bbox == recs[0]["bbox"]
    gt = S.boxes(open_run(config_from_dict(_base(tmp_path, out=str(tmp_path / "c"), predict={"boxes": "gt-jitter"}))),
                 None)
    S.predict(run.cfg, run.ds, "ck.pt", TEST, gt.result, tmp_path / "q")
    assert seen["dets"] is None and "benchmark only" in gt.result["source"]


def test_a_configs_devices_are_checked_before_any_work(tmp_path):
    """`texpose run CONFIG` takes its devices from the file: a missing GPU fails at once, nothing written."""
    import torch

    from texpose.pipeline import run_selfsup
    from texpose.runinfo import DeviceError

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(DeviceError, match="cuda"):
        run_selfsup(config_from_dict(_base(tmp_path, device="cuda")))
    assert not (tmp_path / "out").exists()
