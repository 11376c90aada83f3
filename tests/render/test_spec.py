"""Job specs, sharding and per-frame planning: pure Python, no Blender."""
from __future__ import annotations

import json

import numpy as np
import pytest

from texpose.geometry.camera import project_model
from texpose.render.plan import Planner, frame_rng
from texpose.render.recipes import RecipeContext, bundled_hdris, load_recipe, sample_scene
from texpose.render.shards import shard_frames
from texpose.render.spec import JobError, job_from_dict, load_job


def test_job_roundtrip_and_defaults(tmp_path, gen_mesh_path):
    p = tmp_path / "job.json"
    p.write_text(json.dumps({"objects": [{"path": str(gen_mesh_path), "obj_id": 100,
                                          "material": {"kind": "pbr", "roughness": [0.2, 0.8]}}],
                             "out_dir": "out", "crop": {"enabled": True, "size": 64}}))
    job = load_job(p)
    assert job.objects[0].material.roughness == (0.2, 0.8)
    assert job.crop.size == 64 and job.render.samples == 8
    assert job.out_path == tmp_path / "out"  # relative to the job file


def test_yaml_job(tmp_path, gen_mesh_path):
    p = tmp_path / "job.yaml"
    p.write_text(f"objects:\n  - path: {gen_mesh_path}\n    obj_id: 3\nout_dir: o\nrecipe:\n  name: hdri\n")
    assert load_job(p).recipe.name == "hdri"


@pytest.mark.parametrize("patch, msg", [
    ({"render": {"samples": 0}}, "render.samples"),
    ({"render": {"supersample": 2}}, "supersample"),
    ({"recipe": {"name": "disco"}}, "recipe.name"),
    ({"recipe": {"name": "images"}}, "recipe.images"),
    ({"pose": {"kind": "list"}}, "pose.scene_gt"),
    ({"camera": {"cam_K": [1, 2, 3]}}, "cam_K"),
    ({"objects": []}, "at least one object"),
])
def test_validation_errors(gen_mesh_path, patch, msg):
    d = {"objects": [{"path": str(gen_mesh_path), "obj_id": 1}], "out_dir": "o"}
    d.update(patch)
    with pytest.raises(JobError, match=msg.replace(".", r"\.")):
        job_from_dict(d).validate()


def test_unknown_key_and_missing_file(tmp_path, gen_mesh_path):
    with pytest.raises(JobError, match="unknown key"):
        job_from_dict({"objects": [{"path": "x", "obj_id": 1}], "out_dir": "o", "sampels": 3})
    # types are checked as the loop's config checks them (texpose.config), dotted keys are nesting
    with pytest.raises(JobError, match=r"render\.samples: expected an integer \(got 'many'\)"):
        job_from_dict({"objects": [{"path": "x", "obj_id": 1}], "out_dir": "o", "render": {"samples": "many"}})
    with pytest.raises(JobError, match=r"objects\[0\]\.obj_id|obj_id: expected an integer"):
        job_from_dict({"objects": [{"path": "x", "obj_id": "one"}], "out_dir": "o"})
    job = job_from_dict({"objects": [{"path": "x", "obj_id": 1}], "out_dir": "o", "render.samples": 3,
                         "camera": {"cam_K": [500, 0, 320, 0, 500, 240, 0, 0, 1]}})
    assert job.render.samples == 3 and job.camera.cam_K == [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
    with pytest.raises(JobError, match="not found"):
        job_from_dict({"objects": [{"path": str(tmp_path / "nope.ply"), "obj_id": 1}], "out_dir": "o"}).validate()


def test_shard_frames_partition():
    for n, s in [(10, 3), (7, 7), (5, 8)]:
        parts = [shard_frames(n, s, k) for k in range(s)]
        assert sum(parts, []) == list(range(n))


def test_frame_rng_independent_of_order():
    a = frame_rng(3, 5).random(4)
    frame_rng(3, 4).random(10)
    assert np.array_equal(a, frame_rng(3, 5).random(4))
    assert not np.array_equal(a, frame_rng(3, 6).random(4))


def test_planner_random_views_and_crop(gen_mesh_path):
    job = job_from_dict({"objects": [{"path": str(gen_mesh_path), "obj_id": 100}], "out_dir": "o",
                         "num_frames": 20, "crop": {"enabled": True, "size": 64, "pad_scale": 1.5}})
    pl = Planner(job)
    for f in range(20):
        plan = pl.frame(f)
        assert (plan.width, plan.height) == (64, 64)
        uv = project_model(pl.meshes[0].vertices, plan.T_m2c(0), plan.cam_K)
        # 1.5x padded crop around the projected box: the object fills 1/1.5 of it, centred
        side = max(np.ptp(uv[:, 0]), np.ptp(uv[:, 1]))
        assert abs(side - 64 / 1.5) < 0.6
        assert np.allclose((uv.min(0) + uv.max(0)) / 2, 31.5, atol=0.6)
        d = np.linalg.norm(plan.T_m2c(0)[:3, 3])
        assert 350 < d < 1100
    p1, p2 = pl.frame(3), Planner(job).frame(3)
    assert np.array_equal(p1.T_m2c(0), p2.T_m2c(0)) and np.array_equal(p1.cam_K, p2.cam_K)


def test_material_emission_share(gen_mesh_path):
    """The unlit share is a [lo, hi] range in [0, 1], drawn per frame (after the pose) only
    when used, so that jobs without it plan as before."""
    base = {"path": str(gen_mesh_path), "obj_id": 100}
    with pytest.raises(JobError, match=r"objects\[0\]\.material\.emission"):
        job_from_dict({"objects": [{**base, "material": {"emission": [0.5, 1.5]}}], "out_dir": "o"}).validate()
    plain = job_from_dict({"objects": [base], "out_dir": "o", "num_frames": 8})
    lit = job_from_dict({"objects": [{**base, "material": {"emission": [0.4, 0.9]}}], "out_dir": "o",
                         "num_frames": 8})
    assert lit.objects[0].material.emission == (0.4, 0.9)
    e = [Planner(lit).frame(f).instances[0].emission for f in range(8)]
    assert all(0.4 <= x <= 0.9 for x in e) and len(set(e)) == 8
    p0, p1 = Planner(plain).frame(5), Planner(lit).frame(5)
    assert p0.instances[0].emission == 0.0
    assert np.array_equal(p0.T_m2c(0), p1.T_m2c(0))


def test_planner_full_frame_stays_in_view(gen_mesh_path):
    job = job_from_dict({"objects": [{"path": str(gen_mesh_path), "obj_id": 100}], "out_dir": "o",
                         "num_frames": 20, "camera": {"width": 160, "height": 120,
                                                      "cam_K": [150, 0, 80, 0, 150, 60, 0, 0, 1]},
                         "pose": {"random": {"distance_mm": [400, 600]}}})
    pl = Planner(job)
    for f in range(20):
        plan = pl.frame(f)
        uv = project_model(pl.meshes[0].vertices, plan.T_m2c(0), plan.cam_K)
        assert uv.min() > -0.6 and uv[:, 0].max() < 159.6 and uv[:, 1].max() < 119.6


def test_planner_list_and_match(lmo_root):
    sc = lmo_root / "test" / "000002"
    objs = [{"path": str(lmo_root / "models" / f"obj_{i:06d}.ply"), "obj_id": i} for i in (1, 9)]
    job = job_from_dict({"objects": objs, "out_dir": "o", "pose": {
        "kind": "list", "scene_gt": str(sc / "scene_gt.json"), "scene_camera": str(sc / "scene_camera.json"),
        "im_ids": [3, 8]}})
    pl = Planner(job)
    assert pl.num_frames == 2
    plan = pl.frame(1)
    assert plan.im_id == 8 and sorted(i.obj_id for i in plan.instances) == [1, 9]
    job.pose.kind, job.num_frames = "match", 4
    plan2 = Planner(job).frame(0)
    assert plan2.im_id == 0 and len(plan2.instances) == 2


def test_recipes_sample_plain_data(bg_folder):
    ctx = RecipeContext([(np.zeros(3), 50.0)], np.array([0.0, -600.0, 300.0]),
                        np.array([0.0, 0.894, -0.447]), np.array([0.0, 0.0, 1.0]), -40.0)
    hdris = bundled_hdris()
    assert len(hdris) == 8, hdris
    imgs = sorted(bg_folder.glob("*.png"))
    for name in ("black", "plain", "hdri", "images", "room"):
        sc = sample_scene(load_recipe(name), None, ctx, np.random.default_rng(0), hdris, imgs)
        json.dumps(sc)  # plain data only
        assert sc["recipe"] == name and "background" in sc and "world" in sc
    room = sample_scene(load_recipe("room", {"distractors": [6, 6], "occluders": [1, 1]}), None, ctx,
                        np.random.default_rng(1), hdris, imgs)
    assert {p["name"] for p in room["room"]} >= {"floor", "ceiling", "wall_n"}
    for d in room["distractors"]:  # never intersecting the target's bounding sphere
        assert np.linalg.norm(np.array(d["T"])[:3, 3]) > 50.0 + 0.5 * d["size_mm"]
    with pytest.raises(JobError, match="unknown parameter"):
        load_recipe("hdri", {"strenght": 1})
    with pytest.raises(JobError, match="at most 16"):
        load_recipe("room", {"distractors": [8, 12], "occluders": [0, 5]})


@pytest.mark.parametrize("name", ["black", "plain", "hdri", "images"])
def test_recipes_place_occluders_between_camera_and_target(name, bg_folder):
    """Every recipe can put occluders in front of the target (none by default: old plans unchanged)."""
    cam = np.array([0.0, -600.0, 300.0])
    ctx = RecipeContext([(np.zeros(3), 50.0)], cam, -cam / np.linalg.norm(cam), np.array([0.0, 0.0, 1.0]), -40.0)
    hdris, imgs = bundled_hdris(), sorted(bg_folder.glob("*.png"))
    plain = sample_scene(load_recipe(name), None, ctx, np.random.default_rng(0), hdris, imgs)
    assert plain["distractors"] == []
    rng = np.random.default_rng(0)
    occ = [d for _ in range(20) for d in sample_scene(load_recipe(name, {"occluders": [2, 2]}), None, ctx, rng,
                                                       hdris, imgs)["distractors"]]
    assert 20 <= len(occ) <= 40 and all(d["occluder"] for d in occ)  # a few rejected when too close
    depth = np.linalg.norm(cam)
    for d in occ:
        p = np.array(d["T"])[:3, 3]
        along = (p - cam) @ (-cam / depth)
        assert 0.5 * depth < along < 0.9 * depth  # occluder_depth_frac [0.55, 0.85]
        assert np.linalg.norm(p) > 50.0 + 0.87 * d["size_mm"]  # never inside the target's sphere
        lateral = np.linalg.norm(p - cam - along * (-cam / depth))
        assert lateral < 1.5 * 50.0  # offset_frac <= 1.4 of the target radius: it covers part of the view


def test_planner_poses_from_results_csv(lmo_root, tmp_path):
    """An estimator's BOP results CSV as the pose source (match mode)."""
    from texpose.data.bop import read_scene_gt
    from texpose.data.results import PoseEstimate, write_results

    sc = lmo_root / "test" / "000002"
    gt = read_scene_gt(sc / "scene_gt.json")
    ests = [PoseEstimate(2, im, g.obj_id, 1.0, g.T_m2c) for im in (3, 8) for g in gt[im] if g.obj_id == 9]
    write_results(tmp_path / "est.csv", ests)
    job = job_from_dict({"objects": [{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}],
                         "out_dir": "o", "num_frames": 5,
                         "pose": {"kind": "match", "scene_gt": str(tmp_path / "est.csv"),
                                  "scene_camera": str(sc / "scene_camera.json"), "rot_deg": 0.0,
                                  "lateral_mm": 0.0, "depth_frac": 0.0}})
    pl = Planner(job)
    assert pl.num_frames == 5 and pl.source_ids == [3, 8]
    plan = pl.frame(2)
    src = [g for im in (3, 8) for g in gt[im] if g.obj_id == 9]
    assert any(np.allclose(plan.T_m2c(0)[:3, 3], g.T_m2c[:3, 3]) for g in src)


def test_cli_rerender_flags_pick_images_and_backgrounds(lmo_root, tmp_path):
    """Re-render mode: --images picks images of --poses, --backgrounds is the photo folder; --images
    with a job file (which lists its own images) is an error, not silently ignored."""
    import argparse

    from texpose.data.io import DataError
    from texpose.render.cli import add_render_parser, job_from_args

    ap = argparse.ArgumentParser()
    add_render_parser(ap.add_subparsers())
    sc = lmo_root / "test" / "000002"
    (tmp_path / "bg").mkdir()
    a = ap.parse_args(["render", "--models", str(lmo_root / "models"), "--poses", str(sc / "scene_gt.json"),
                       "--cameras", str(sc / "scene_camera.json"), "--out", str(tmp_path / "o"), "--images", "3,8",
                       "--recipe", "images", "--backgrounds", str(tmp_path / "bg")])
    job = job_from_args(a)
    assert job.pose.kind == "list" and job.pose.im_ids == [3, 8]
    assert job.recipe.name == "images" and job.recipe.images == str((tmp_path / "bg").resolve())
    job_file = tmp_path / "job.json"
    job_file.write_text(json.dumps({"objects": [{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}],
                                    "out_dir": "o"}))
    with pytest.raises(DataError, match="--images picks images of --poses"):
        job_from_args(ap.parse_args(["render", str(job_file), "--images", "3"]))
    # --quality sets the preset's settings; --samples given beside it wins
    job = job_from_args(ap.parse_args(["render", str(job_file), "--quality", "high", "--samples", "16"]))
    assert (job.render.samples, job.render.denoise, job.render.denoise_quality) == (16, "oidn", "balanced")
    job = job_from_args(ap.parse_args(["render", str(job_file), "--denoise", "cycles"]))
    assert (job.render.samples, job.render.denoise) == (8, "cycles")


@pytest.mark.parametrize("name", ["plain", "hdri", "images"])
def test_recipes_scatter_distractors_beside_the_targets(name, bg_folder):
    """distractors: object-sized primitives offset across the view by distractor_ring_mm and along it by
    distractor_depth_mm, in front of the camera, never intersecting a target or each other."""
    cam = np.array([0.0, -600.0, 300.0])
    axis = -cam / np.linalg.norm(cam)
    targets = [(np.zeros(3), 50.0), (np.array([120.0, 0.0, 0.0]), 40.0)]
    ctx = RecipeContext(targets, cam, axis, np.array([0.0, 0.0, 1.0]), -40.0)
    hdris, imgs = bundled_hdris(), sorted(bg_folder.glob("*.png"))
    rng = np.random.default_rng(0)
    for _ in range(10):
        ds = sample_scene(load_recipe(name, {"distractors": [3, 8]}), None, ctx, rng, hdris, imgs)["distractors"]
        assert 1 <= len(ds) <= 8 and not any(d["occluder"] for d in ds)
        spheres = list(targets)
        for d in ds:
            p, r = np.array(d["T"])[:3, 3], 0.87 * d["size_mm"]
            assert 30.0 <= d["size_mm"] <= 160.0 and (p - cam) @ axis > d["size_mm"]
            assert all(np.linalg.norm(p - c) > rc + r for c, rc in spheres)
            assert min(np.linalg.norm(p - c) for c, _ in targets) < 50.0 + 80.0 + 400.0 + 300.0  # near them
            spheres.append((p, r))


def test_render_cache_keys_follow_what_changes_the_images():
    """Fields added later stay out of the keys at their old behaviour (earlier caches keep their keys), and a
    denoiser's settings count only with that denoiser."""
    from texpose.render.spec import RenderSettings
    from texpose.runinfo import config_key

    key = config_key(RenderSettings())
    assert not {"denoise_quality", "clamp_indirect", "filter_glossy", "light_tree", "denoise_world",
                "adaptive_min_samples"} & set(key)
    assert config_key(RenderSettings(denoise_world="keep")) == key  # no denoiser: irrelevant
    assert config_key(RenderSettings(adaptive_min_samples=4)) != key
    auto, filt = (config_key(RenderSettings(denoise="oidn", denoise_world=w)) for w in ("auto", "filter"))
    assert auto != filt and "denoise_world" not in filt  # filter: the renders of the first OIDN version
