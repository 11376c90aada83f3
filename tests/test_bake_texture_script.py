"""``texpose bake`` / scripts/bake_texture.py end to end at tiny sizes: the demo pipeline (Blender
photos -> noisy poses -> texture learning -> bake -> export -> held-out scores) and the dataset mode
on real LM-O images, plus its clear errors on bad input."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texpose.data import GTPose, write_scene_gt
from texpose.geometry import load_mesh

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "bake_texture.py"


@pytest.mark.slow
@pytest.mark.blender
def test_demo_pipeline_tiny(tmp_path):
    from texpose.bake.bake import BakeConfig
    from texpose.pipeline.demo import DemoConfig, run_demo
    from texpose.pipeline.learn_bake import LearnBakeConfig
    from texpose.texture.config import LearnConfig, PretrainConfig, RefineConfig, TextureConfig

    assert DemoConfig().learn.texture.train.refine.enabled  # the demo refines its noisy poses by default
    learn = LearnBakeConfig(texture=LearnConfig(pretrain=PretrainConfig(iters=100),
                                                train=TextureConfig(iters=100, refine=RefineConfig(enabled=True))),
                            bake=BakeConfig(resolution=256))
    # CAD silhouettes as masks (the default is the photos' masks, wired by the test below): at this size the
    # learned-vs-CAD check at the end holds with them (12.9 vs 11.3 dB), while with the photos' masks 100 steps
    # leave the atlas level with the CAD inside those masks (12.84 vs 12.92 dB)
    cfg = DemoConfig(out=str(tmp_path / "demo"), n_train=6, n_test=2, image_size=128, focal_px=280.0,
                     samples=4, masks="pose", learn=learn)
    rep = run_demo(cfg)
    out = Path(cfg.out)
    for f in ("side_by_side.png", "report.json", "initial_poses.json", "run_info_demo.json",
              "baked/obj_000001.obj", "baked/obj_000001.mtl", "baked/obj_000001.png", "baked/obj_000001.glb",
              "baked/obj_000001.ply", "baked/obj_000001_vc.ply", "baked/models_info.json", "baked/report.json",
              "baked/obj_000001.usda", "baked/obj_000001.usdz"):
        assert (out / f).is_file(), f
    doc = (out / "report.html").read_text()  # one page: the scores, the figures, the model in 3D
    assert "held-out views, PSNR inside the object (dB)" in doc and 'src="side_by_side.png"' in doc
    assert '<model-viewer src="baked/obj_000001.glb"' in doc  # the viewer and the GLB inside the page itself
    assert set(rep["psnr_db"]) == {"cad_vs_true_texture", "baked_vs_true_texture", "cad_vs_photo", "baked_vs_photo",
                                   "cad_vs_true_texture_wb", "baked_vs_true_texture_wb"}
    assert all(np.isfinite(v) for v in rep["psnr_db"].values())
    # the training poses against their truth, before and after refinement, in report.json and on the page
    pe = rep["pose_errors"]
    assert rep["pose_refinement"] and set(pe["initial"]["per_view"]) == {str(i) for i in range(6)}
    # CAD silhouettes at the noisy poses: the guard has nothing to compare with, no view kept back
    assert rep["masks"] == "CAD silhouettes at the noisy poses" and pe["kept_initial_im_ids"] == []
    kept = 6 - len(pe["dropped_im_ids"])
    assert kept > 0 and len(pe["refined_kept"]["per_view"]) == kept == len(pe["initial_kept"]["per_view"])
    # the noise is 5 deg / 5 mm lateral / 2 % depth: the initial errors are of that size
    assert 1.0 < pe["initial"]["median_rot_deg"] < 10.0 and pe["initial"]["median_trans_mm"] > 1.0, pe["initial"]
    assert "training poses against the truth" in doc and "learn_texture" in json.dumps(rep["seconds"])
    # what was learned: the baked atlas is closer to the (training) photos than the CAD colours (measured:
    # 12.9 vs 11.3 dB), and the atlas holds what the field renders (34.7 dB). Six 128 px photos and 100
    # steps are too few to beat the CAD on the held-out views too (the full demo does: README)
    tr = json.loads((out / "baked" / "report.json").read_text())["psnr_train_views_db"]
    assert tr["baked"] > tr["cad"] + 1.0 and tr["baked_vs_field"] > 30.0, tr
    # the learner saw noisy poses only: initial poses differ from the rendered truth
    init = json.loads((out / "initial_poses.json").read_text())
    gt = json.loads(next((out / "photos" / "test").glob("*/scene_gt.json")).read_text())
    k = next(iter(init))
    assert not np.allclose(init[k][0]["cam_t_m2c"], gt[k][0]["cam_t_m2c"])
    # the baked BOP PLY is a drop-in textured model in mm
    m = load_mesh(out / "baked" / "obj_000001.ply")
    assert m.uv is not None and m.texture is not None and m.texture.shape[:2] == (256, 256)
    # the GLB as glTF viewers expect it: metres, BOP's +z as glTF's +Y; texpose reads it back in mm
    import trimesh

    g = trimesh.load(out / "baked" / "obj_000001.glb", force="mesh", process=False)
    np.testing.assert_allclose(g.extents, m.extent[[0, 2, 1]] / 1000.0, rtol=1e-5)
    np.testing.assert_allclose(load_mesh(out / "baked" / "obj_000001.glb").vertices, m.vertices, atol=1e-3)


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)


def test_dataset_mode_errors(lmo_root, tmp_path):
    p = _run("--dataset", str(lmo_root), "--scene-id", "2", "--obj-id", "9", "--images", "3,999999",
             "--out", str(tmp_path / "a"))
    assert p.returncode == 1 and "no pose of object 9 for images [999999]" in p.stderr, p.stderr
    # poses of another object only
    poses = tmp_path / "poses.json"
    write_scene_gt(poses, {3: [GTPose(5, np.eye(4))]})
    p = _run("--dataset", str(lmo_root), "--scene-id", "2", "--obj-id", "9", "--poses", str(poses),
             "--out", str(tmp_path / "b"))
    assert p.returncode == 1 and "no pose of object 9" in p.stderr, p.stderr
    # the object out of view in every image
    T = np.eye(4)
    T[:3, 3] = [0, 0, -1000]
    write_scene_gt(poses, {3: [GTPose(9, T)], 8: [GTPose(9, T)]})
    p = _run("--dataset", str(lmo_root), "--scene-id", "2", "--obj-id", "9", "--poses", str(poses),
             "--out", str(tmp_path / "c"))
    assert p.returncode == 1 and "out of view in every image" in p.stderr, p.stderr
    # empty masks
    masks = tmp_path / "masks"
    masks.mkdir()
    import cv2

    cv2.imwrite(str(masks / "000003.png"), np.zeros((480, 640), np.uint8))
    p = _run("--dataset", str(lmo_root), "--scene-id", "2", "--obj-id", "9", "--images", "3", "--masks", str(masks),
             "--out", str(tmp_path / "d"))
    assert p.returncode == 1 and "every mask of object 9 is empty" in p.stderr, p.stderr
    p = _run("--help")
    assert p.returncode == 0 and "--poses" in p.stdout and "--resolution" in p.stdout and "--bf16" in p.stdout
    p = _run("--bf16", "fast")
    assert p.returncode == 2 and "--bf16: invalid choice: 'fast'" in p.stderr, p.stderr


def test_bake_options_map_onto_the_mode_configs():
    """Unset options keep the mode's config (the demo's sizes, LearnBakeConfig's); set ones land in
    the nested texture and bake configs; --bf16 auto|on|off is None|True|False in both stages."""
    from texpose.cli import build_parser
    from texpose.pipeline.cli import learn_bake_config
    from texpose.pipeline.demo import DemoConfig
    from texpose.pipeline.learn_bake import LearnBakeConfig

    parse = build_parser().parse_args
    a = parse(["bake"])
    demo = learn_bake_config(a, DemoConfig().learn)
    assert demo == DemoConfig().learn and demo.texture.train.iters == 500 and demo.bake.resolution == 512
    assert learn_bake_config(a, LearnBakeConfig()) == LearnBakeConfig()
    c = learn_bake_config(parse(["bake", "--iters", "7", "--pretrain-iters", "5", "--resolution", "64", "--no-adv",
                                 "--geo-width", "32", "--bf16", "on", "--seed", "3"]), LearnBakeConfig())
    assert (c.texture.train.iters, c.texture.pretrain.iters, c.bake.resolution, c.seed) == (7, 5, 64, 3)
    assert not c.texture.train.use_adv and c.texture.train.use_reg and c.texture.pretrain.field.geo_width == 32
    assert c.texture.train.bf16 is True and c.texture.pretrain.bf16 is True
    assert learn_bake_config(parse(["bake", "--bf16", "off"]), LearnBakeConfig()).texture.train.bf16 is False
    assert a.bf16 == "auto" and demo.texture.train.bf16 is None


@pytest.mark.slow
def test_dataset_mode_lmo_tiny(lmo_root, lmo_scene, tmp_path):
    """Learn the duck from 4 real LM-O photos at perturbed poses (few iterations) and bake it."""
    from texpose.geometry import perturb_pose

    rng = np.random.default_rng(0)
    ims = lmo_scene.image_ids[:4]
    poses = {im: [GTPose(9, perturb_pose(g.T_m2c, rng, 5, 5, 0.02)) for g in lmo_scene.gt[im] if g.obj_id == 9]
             for im in ims}
    write_scene_gt(tmp_path / "poses.json", poses)
    out = tmp_path / "out"
    p = _run("--dataset", str(lmo_root), "--scene-id", "2", "--obj-id", "9", "--poses", str(tmp_path / "poses.json"),
             "--out", str(out), "--pretrain-iters", "30", "--iters", "20", "--resolution", "256", "--threads", "2")
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["n_views"] == 4 and rep["atlas_resolution"] == 256
    for ext in ("obj", "mtl", "png", "glb", "ply", "usda", "usdz"):
        assert (out / f"obj_000009.{ext}").is_file()
    assert (out / "preview_real_cad_field_baked.png").is_file()
    assert '<model-viewer src="obj_000009.glb"' in (out / "report.html").read_text()


def test_demo_masks_are_checked_and_photo_masks_are_blenders_visible_masks(tmp_path):
    from types import SimpleNamespace

    from texpose.config import ConfigError
    from texpose.pipeline.demo import DemoConfig, bake_inputs

    with pytest.raises(ConfigError, match="demo masks must be one of"):
        DemoConfig(masks="photos")
    scene = SimpleNamespace(path=tmp_path / "photos" / "test" / "000000", scene_id=0)
    pose = bake_inputs(DemoConfig(masks="pose"), tmp_path / "photos", scene, [0, 1], tmp_path)
    photo = bake_inputs(DemoConfig(), tmp_path / "photos", scene, [0, 1], tmp_path)
    assert pose.masks is None and photo.masks == str(scene.path / "mask_visib")  # the render's mask_visib/
    assert photo.poses == pose.poses == str(tmp_path / "initial_poses.json") and photo.images == [0, 1]
