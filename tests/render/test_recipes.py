"""One tiny render per scene recipe: plausible images and valid labels."""
from __future__ import annotations

import numpy as np
import pytest

from texpose.data.bop import read_scene_gt, read_scene_gt_info
from texpose.data.io import read_exr, read_image, read_json, read_mask, read_rgb
from texpose.render.labels import background_image
from texpose.render.runner import run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender


@pytest.mark.parametrize("recipe", ["plain", "hdri", "images", "room"])
def test_recipe(recipe, tiny_job, gen_mesh_path, lmo_root, bg_folder):
    objs = [{"path": str(lmo_root / "models" / "obj_000001.ply"), "obj_id": 1},
            {"path": str(gen_mesh_path), "obj_id": 100, "material": {"kind": "pbr", "roughness": [0.2, 0.9],
                                                                     "metallic": [0.0, 0.5]}}]
    params = {"distractors": [4, 4], "occluders": [1, 1]} if recipe == "room" else {}
    if recipe == "hdri":  # one occluder straight in front of object 0, near enough to the camera to fit
        params = {"occluders": [1, 1], "occluder_offset_frac": [0.0, 0.2], "occluder_depth_frac": [0.5, 0.6],
                  "occluder_size_mm": [20.0, 25.0]}
    d = tiny_job(objs, num_frames=2, recipe={"name": recipe, "images": str(bg_folder), "params": params},
                 pose={"random": {"distance_mm": [300.0, 400.0], "objects_per_frame": 2, "scatter_mm": 80.0}})
    out = run_job(job_from_dict(d).validate(), progress=False)
    chunk = out / "train_pbr" / "000000"
    gts, infos = read_scene_gt(chunk / "scene_gt.json"), read_scene_gt_info(chunk / "scene_gt_info.json")
    assert sorted(gts) == [0, 1]
    for im in gts:
        rgb = read_rgb(chunk / "rgb" / f"{im:06d}.png")
        assert rgb.shape == (80, 96, 3) and rgb.std() > 3  # not a blank image
        ex = read_exr(chunk / "coords" / f"{im:06d}.exr")
        depth = read_image(chunk / "depth" / f"{im:06d}.png")
        rec = read_json(chunk / ".done" / f"{im:06d}.json")
        for k, info in enumerate(infos[im]):
            mv = read_mask(chunk / "mask_visib" / f"{im:06d}_{k:06d}.png")
            m = read_mask(chunk / "mask" / f"{im:06d}_{k:06d}.png")
            assert (mv & ~m).sum() <= 2  # visible part inside the silhouette
            assert info.px_count_visib == mv.sum() and info.px_count_all == m.sum()
            assert np.array_equal(ex["inst"] == k, mv)
            assert (depth[mv] > 0).all()
        assert mv.sum() > 0 or infos[im][0].px_count_visib > 0
        bg = ex["inst"] < 0
        if recipe == "plain":  # flat colour behind the objects
            col = np.round(np.array(rec["scene"]["background"]["color"]) * 255)
            far = bg & (depth == 0)
            assert np.abs(rgb[far].astype(float) - col).max() <= 1.0
        if recipe == "images":  # the photo behind the objects
            b = rec["scene"]["background"]
            photo = np.round(background_image(b["path"], 80, 96, b["flip"], b["offset"]) * 255)
            far = bg & (depth == 0)
            assert np.abs(rgb[far].astype(float) - photo[far]).max() <= 1.0
        if recipe == "hdri":
            assert rgb[bg].std() > 1.0 and rec["scene"]["world"]["path"].endswith(".exr")
        if recipe == "room":  # closed room: every pixel has depth; distractors/occluders exist
            assert (depth > 0).all()
    if recipe in ("room", "hdri"):  # an occluder or distractor hides part of a target in some frame
        assert any(i.visib_fract < 0.999 for im in infos for i in infos[im])
    if recipe == "hdri":
        assert all(sum(d["occluder"] for d in read_json(chunk / ".done" / f"{im:06d}.json")["scene"]["distractors"])
                   == 1 for im in gts)
