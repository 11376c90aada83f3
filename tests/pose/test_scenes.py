"""Blender scene renders of several LM-O objects together as pose training data, cached by their job."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from texpose.data.bop import BopDataset
from texpose.pose.scenes import SceneRenderConfig, render_scenes, scene_render_job
from texpose.render.spec import RenderSettings

TINY = SceneRenderConfig(frames=2, objects_per_frame=3, objects=[5, 9], recipe="plain", occluders=(0, 0),
                         render=RenderSettings(samples=2, coords=False))


def test_scene_job_places_the_objects_in_the_dataset_camera(lmo_root, tmp_path):
    ds = BopDataset(lmo_root)
    job = scene_render_job(ds, [5, 9], TINY, (550.0, 1250.0), 3, tmp_path)
    assert [o.obj_id for o in job.objects] == [5, 9] and not job.crop.enabled
    assert (job.camera.width, job.camera.height) == (640, 480) and job.pose.random.objects_per_frame == 3
    assert job.pose.random.distance_mm == (550.0, 1250.0) and job.num_frames == 2 and job.seed == 3


def test_physics_scene_renders_drop_the_objects_together(lmo_root, tmp_path):
    """recipe physics: the models dropped with primitives onto a room's floor (texpose.render.physics), no
    floating occluders; objects_per_frame of them a scene, capped by the models shown."""
    ds = BopDataset(lmo_root)
    job = scene_render_job(ds, [5, 9], replace(TINY, recipe="physics", occluders=(0, 2)), (550.0, 1250.0), 3,
                           tmp_path).validate()
    assert job.pose.kind == "physics" and job.recipe.name == "physics" and job.recipe.params == {}
    assert job.pose.physics.targets == (2, 2) and job.pose.physics.primitives == (2, 6)
    assert job.pose.random.distance_mm == (550.0, 1250.0)
    job = scene_render_job(ds, [5, 9], replace(TINY, recipe="physics", distractors=(1, 3)), (550.0, 1250.0), 3,
                           tmp_path)
    assert job.pose.physics.primitives == (1, 3)


def test_scene_renders_show_every_model_of_the_dataset_by_default(lmo_root):
    from texpose.data.io import DataError
    from texpose.pose.scenes import scene_objects

    ds = BopDataset(lmo_root)
    assert scene_objects(ds, [9], SceneRenderConfig()) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert scene_objects(ds, [9], TINY) == [5, 9]
    with pytest.raises(DataError, match=r"objects \[1\] are not among the scene renders' objects \[5, 9\]"):
        scene_objects(ds, [1, 9], TINY)


@pytest.mark.blender
def test_scene_renders_feed_training_and_are_reused(lmo_root, tmp_path):
    from texpose.pose.config import PoseModelConfig, PoseTrainConfig
    from texpose.pose.run import train_pose
    from texpose.pose.train import load_checkpoint

    ds = BopDataset(lmo_root)
    root = render_scenes(ds, [5, 9], TINY, (550.0, 1250.0), 0, tmp_path / "a", threads=1, progress=False)
    sds = BopDataset(root)
    scenes = sds.scene_ids("train_pbr")
    gts = [g for s in scenes for gl in sds.scene(s, "train_pbr").gt.values() for g in gl]
    assert len(gts) == 2 * 3 and {g.obj_id for g in gts} <= {5, 9}
    frame = next((root / "train_pbr" / f"{scenes[0]:06d}" / "rgb").iterdir())
    stamp = frame.stat().st_mtime_ns
    # the same settings elsewhere: the same folder, nothing rendered again; other settings: a new folder
    again = render_scenes(ds, [5, 9], replace(TINY, cache_dir=str(root.parent)), (550.0, 1250.0), 0, tmp_path / "b",
                          threads=1, progress=False)
    assert again == root and frame.stat().st_mtime_ns == stamp
    other = scene_render_job(ds, [5, 9], replace(TINY, frames=3), (550.0, 1250.0), 0, "")
    assert other != scene_render_job(ds, [5, 9], TINY, (550.0, 1250.0), 0, "")

    cfg = PoseTrainConfig(obj_ids=[5, 9], model=PoseModelConfig(input_size=32, num_objects=2), num_synth=0,
                          scenes=replace(TINY, cache_dir=str(root.parent)), crops_per_instance=1, iterations=2,
                          batch_size=4, threads=1)
    ck = load_checkpoint(train_pose(cfg, lmo_root, tmp_path / "train", progress=False))
    assert ck["iteration"] == 2 and ck["obj_ids"] == [5, 9]
    assert not (tmp_path / "train" / "scene_renders").exists()  # it used the shared cache
    assert np.isfinite(ck["history"][-1]["total"])
