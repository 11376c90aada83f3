"""Blender scene renders of a dataset's objects together: the estimator's photoreal training data.

The role of BOP's PBR renders: full frames of the dataset's camera with several of its CAD models
at once (the first at the LM-O distances seen from the upper hemisphere, the others scattered
around it at random rotations without intersecting, so they occlude each other), the recipe's
background and light (``hdri``: the bundled HDRIs; ``room``), random occluders, exact labels from
the render toolkit (amodal boxes, visible masks). :func:`texpose.pose.bop_source.bop_crops` crops
each visible instance with dynamic zoom-in box noise, as on the real images.

Rendering is an artifact cached by its job: the folder name is the hash of everything that makes
the images (:func:`~texpose.runinfo.config_key` of the job without its output folder), so every
training run with the same settings reuses the same renders, and an interrupted render resumes.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar
from pathlib import Path

from ..data.bop import BopDataset
from ..data.io import DataError
from ..render.spec import (CameraSpec, CropSpec, JobSpec, MaterialSpec, ObjectSpec, PhysicsScenes, PoseSource,
                           RandomViews, RecipeSpec, RenderSettings)
from ..runinfo import config_key, key_hash


@dataclass
class SceneRenderConfig:
    """Scene renders mixed into training (``frames`` 0: none)."""

    frames: int = 0                      # full frames; each gives ``objects_per_frame`` instances
    objects_per_frame: int = 6           # drawn with replacement from ``objects``
    objects: list[int] | None = None     # the models shown; None: every model of the dataset, so that one
                                         # render set serves every object's training (the others are distractors)
    recipe: str = "hdri"                 # hdri | room | images | plain | physics (texpose/render/blender_scenes/;
                                         # physics: objects_per_frame of the models dropped together with
                                         # distractor primitives onto a room's floor, 3 views a scene)
    backgrounds: str | None = None       # photo folder of the images / room recipes
    occluders: tuple[int, int] = (0, 2)  # random primitives per frame in front of the first object
    distractors: tuple[int, int] = (0, 0)  # random object-sized primitives beside / behind the objects
    elevation_deg: tuple[float, float] = (-10.0, 89.0)  # camera above the first object's xy plane
    scatter_mm: float = 150.0            # the other objects' offsets from the first (z: 0.3 x this)
    max_truncation: float = 0.1          # share of the first object's box that may leave the frame
    render: RenderSettings = field(default_factory=lambda: RenderSettings(samples=8, coords=False))
    cache_dir: str | None = None         # where renders are kept by their hash; None: OUT/scene_renders
    shards: int = 1                      # BOP chunks, rendered in parallel by the ray executor
    executor: str = "local"              # local | ray (texpose render --executor; the same renders)
    ray_address: str | None = None       # a running Ray cluster; None: a local instance
    KEY_SINCE: ClassVar[dict] = {"shards": 1}  # added later; at 1 the keys of earlier runs stay


def scene_render_job(dataset: BopDataset, obj_ids: list[int], cfg: SceneRenderConfig,
                     depth_mm: tuple[float, float], seed: int, out_dir: str | Path) -> JobSpec:
    """The Blender job of ``cfg.frames`` scene frames of ``obj_ids`` (CAD colours) in ``dataset``'s camera."""
    cam = dataset.camera
    if cam is None or not cam.has_K:
        raise DataError(f"{dataset.root / 'camera.json'}: scene renders need the dataset's full-image camera "
                        f"(width, height, fx, fy, cx, cy)")
    views = RandomViews(distance_mm=tuple(depth_mm), elevation_deg=tuple(cfg.elevation_deg), inplane_deg=(-45.0, 45.0),
                        max_truncation=cfg.max_truncation, objects_per_frame=cfg.objects_per_frame,
                        scatter_mm=cfg.scatter_mm)
    pose = PoseSource(kind="random", random=views)
    if cfg.recipe == "physics":  # BOP's PBR scenes: what rests on the floor, nothing floating
        n = min(cfg.objects_per_frame, len(obj_ids))
        phys = PhysicsScenes(views_per_scene=3, targets=(n, n))
        if cfg.distractors[1] > 0:
            phys = replace(phys, primitives=tuple(cfg.distractors))
        pose = PoseSource(kind="physics", random=views, physics=phys)
    return JobSpec(objects=[ObjectSpec(path=str(Path(dataset.model_path(o)).resolve()), obj_id=o, material=MaterialSpec(kind="mesh"))
                            for o in obj_ids],
                   out_dir=str(out_dir), num_frames=cfg.frames, seed=seed, split="train_pbr", shards=cfg.shards,
                   pose=pose,
                   camera=CameraSpec(cam_K=cam.K.reshape(-1).tolist(), width=cam.width, height=cam.height),
                   crop=CropSpec(enabled=False),
                   recipe=RecipeSpec(name=cfg.recipe, images=cfg.backgrounds,
                                     params={} if cfg.recipe == "physics" else _recipe_params(cfg)),
                   render=cfg.render)


def _recipe_params(cfg: SceneRenderConfig) -> dict:
    # distractors only when asked for: the job's hash (the render cache's key) stays that of older caches
    out = {"occluders": list(cfg.occluders)}
    if cfg.distractors[1] > 0:
        out["distractors"] = list(cfg.distractors)
    return out


def scene_objects(dataset: BopDataset, obj_ids: list[int], cfg: SceneRenderConfig) -> list[int]:
    """The models of the scene renders: ``cfg.objects`` or all of the dataset's; they must show ``obj_ids``."""
    shown = list(cfg.objects or sorted(dataset.models_info) or obj_ids)
    missing = sorted(set(obj_ids) - set(shown))
    if missing:
        raise DataError(f"objects {missing} are not among the scene renders' objects {shown}")
    return shown


def render_scenes(dataset: BopDataset, obj_ids: list[int], cfg: SceneRenderConfig, depth_mm: tuple[float, float],
                  seed: int, out_dir: str | Path, threads: int | None = None, progress: bool = True) -> Path:
    """Render (or reuse) scene frames showing ``obj_ids`` (:func:`scene_objects`); returns the BOP dataset
    root holding them (split train_pbr)."""
    from ..render.runner import run_job

    root = Path(cfg.cache_dir) if cfg.cache_dir else Path(out_dir) / "scene_renders"
    job = scene_render_job(dataset, scene_objects(dataset, obj_ids, cfg), cfg, depth_mm, seed, "")
    d = root / f"scenes_{key_hash(config_key(job))}"
    run_job(replace(job, out_dir=str(d)), workers=1 if cfg.executor == "local" else cfg.shards, threads=threads,
            progress=progress, executor=cfg.executor, ray_address=cfg.ray_address)
    return d


def add_scene_execution_arguments(t) -> None:
    """The scene renders' executor and quality flags of train-pose and train-detector."""
    from ..render.spec import QUALITY_PRESETS

    t.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="the scene renders' executor (texpose render --executor); the same renders")
    t.add_argument("--ray-address", default=None, help="a running Ray cluster for the scene renders")
    t.add_argument("--scene-shards", type=int, default=1,
                   help="BOP chunks of the scene renders (Ray renders them in parallel; part of their cache key)")
    t.add_argument("--scene-quality", choices=tuple(QUALITY_PRESETS), default=None,
                   help="render quality of the scene renders (texpose render --quality; default fast)")


def apply_scene_execution_arguments(scenes: SceneRenderConfig, args) -> SceneRenderConfig:
    """``scenes`` with the flags of :func:`add_scene_execution_arguments`."""
    from ..render.spec import quality_settings

    if args.scene_quality:
        scenes = replace(scenes, render=replace(scenes.render, **quality_settings(args.scene_quality, "--scene-quality")))
    scenes = replace(scenes, executor=args.executor, ray_address=args.ray_address, shards=args.scene_shards)
    return scenes


__all__ = ["SceneRenderConfig", "scene_render_job", "scene_objects", "render_scenes"]
