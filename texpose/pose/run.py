"""High-level training from datasets (what `texpose train-pose` and the self-supervision loop call)."""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import seed_sequence
from ..data.bop import BopDataset
from ..data.io import DataError, atomic_path
from ..runinfo import check_device
from .bank import CropBank
from .config import PoseModelConfig, PoseTrainConfig
from .objects import ObjectModel
from .synth import SynthConfig, synth_bank


def load_objects(dataset: BopDataset, obj_ids: list[int]):
    """(ObjectModel list, MeshRaycaster list) of a dataset's CAD models (models_info symmetries)."""
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster

    objs, casters = [], []
    for oid in obj_ids:
        mesh = load_mesh(dataset.model_path(oid))
        objs.append(ObjectModel.from_mesh(oid, mesh, dataset.models_info.get(oid)))
        casters.append(MeshRaycaster(mesh))
    return objs, casters


def synth_config_for(dataset: BopDataset, **overrides) -> SynthConfig:
    """SynthConfig with the dataset's camera (camera.json) when it has one with intrinsics; a camera.json
    of zoomed crops (size only, cam_K per image) is no full-image camera: the defaults stay."""
    cfg = SynthConfig()
    cam = dataset.camera
    if cam is not None and cam.has_K:
        cfg = replace(cfg, width=cam.width, height=cam.height, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy)
    return replace(cfg, **overrides)


def training_synth_config(dataset: BopDataset, cfg: PoseTrainConfig) -> SynthConfig:
    """The ray-cast crops a training run of ``cfg`` draws (views, depths, supersampling, highlights and the
    object's colour jitter) in the dataset's camera."""
    return synth_config_for(dataset, views=cfg.views, depth_mm=tuple(cfg.depth_mm), supersample=cfg.supersample,
                            p_specular=cfg.p_specular, object_jitter=cfg.object_jitter)


def synth_cache_name(input_size: int, cfg: PoseTrainConfig) -> str:
    """File name of the ray-cast crops of a training run in its folder (reused by a fine-tune)."""
    # v2: each crop from its own generator (synth_bank), the same with any number of workers;
    # v3: lit from the camera's side, area-sampled (ss: rays per pixel side), coverage as fg
    look = f"_spec{cfg.p_specular:g}_oj{cfg.object_jitter:g}" if cfg.p_specular or cfg.object_jitter else ""
    return f"synth_crops_{input_size}_{cfg.num_synth}_{cfg.views}_ss{cfg.supersample}{look}_s{cfg.seed}_v3.npz"


def mesh_digest(mesh) -> str:
    """Content hash of a mesh's geometry and colours (a cache key that follows the data, not its path)."""
    import hashlib

    h = hashlib.sha256()
    for a in (mesh.vertices, mesh.faces, mesh.vertex_colors, mesh.uv, mesh.texture):
        h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def load_textured(cfg: PoseTrainConfig, dataset: BopDataset, cad_meshes: list) -> list:
    """The meshes of ``cfg.textured_models`` (one per object), checked: coloured, and the dataset model's shape
    (bounds within 1 mm: the xyz labels and the estimator's NOCS box are the CAD model's)."""
    return [load_textured_model(path, cad, oid, dataset.model_path(oid))
            for oid, path, cad in zip(cfg.obj_ids, cfg.textured_models, cad_meshes)]


def load_textured_model(path, cad, obj_id: int, cad_path):
    """One textured model of object ``obj_id``, checked against its CAD mesh ``cad`` (read from ``cad_path``):
    coloured, and the same shape (bounds within 1 mm). A :class:`DataError` (or MeshError) names the file."""
    from ..geometry.mesh import load_mesh

    m = load_mesh(path)  # a MeshError names the file
    if m.vertex_colors is None and (m.uv is None or m.texture is None):
        raise DataError(f"{path}: textured model of object {obj_id} has neither vertex colours nor a UV texture")
    gap = max(np.abs(m.bbox_min - cad.bbox_min).max(), np.abs(m.bbox_max - cad.bbox_max).max())
    if gap > 1.0:
        raise DataError(f"{path}: its bounds differ from {cad_path}'s by {gap:.1f} mm: not a "
                        f"texture of object {obj_id}'s model (both in mm, BOP model frame)")
    return m


def textured_bank(cfg: PoseTrainConfig, dataset: BopDataset, objs: list, cad_meshes: list, synth: SynthConfig,
                  out: Path, resume: bool, workers: int, progress: bool) -> CropBank:
    """``cfg.num_textured`` ray-cast crops of each of ``cfg.textured_models``, drawn as the CAD crops are but from
    their own stream (other poses), labelled in the CAD model's NOCS box; cached in OUT by the meshes' content."""
    from ..config import derive_seed

    meshes = load_textured(cfg, dataset, cad_meshes)
    S = cfg.model.input_size
    digest = "-".join(mesh_digest(m) for m in meshes)
    base = synth_cache_name(S, replace(cfg, num_synth=cfg.num_textured)).removeprefix("synth_crops_")
    lo, hi = cfg.textured_emission
    cache = out / f"textured_crops_{digest}{f'_em{lo:g}-{hi:g}' if hi > 0 else ''}_{base}"
    if resume and cache.is_file():
        return CropBank.load(cache)
    bank = synth_bank(meshes, [o.syms for o in objs], cfg.num_textured, S, derive_seed(cfg.seed, "textured_crops"),
                      replace(synth, emission=(lo, hi)), workers, progress, boxes=[o.nocs for o in objs],
                      desc="ray-cast textured crops")
    bank.save(cache)
    return bank


def clutter_backgrounds(ds: BopDataset, cfg: PoseTrainConfig, synth: SynthConfig, out: Path, resume: bool,
                        progress: bool):
    """The clutter images of ``augment.backgrounds="clutter"`` (texpose.pose.clutter), cached in OUT: the
    dataset's models other than the trained ones (all of them where there are no others) in front of photo
    and procedural backgrounds, at the training distances, seen with the dataset camera's focal length."""
    import torch

    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from .augment import Augmenter
    from .clutter import clutter_images, clutter_tensor

    a = cfg.augment
    ids = sorted(set(ds.models_info) - set(cfg.obj_ids)) or list(cfg.obj_ids)
    key = f"{a.clutter_images}_{a.clutter_size}_{a.clutter_objects[0]}-{a.clutter_objects[1]}_s{cfg.seed}_" \
          f"{'-'.join(map(str, ids))}"
    cache = out / f"clutter_{key}.npz"
    if resume and cache.is_file():
        with np.load(cache) as z:
            return clutter_tensor(z["images"])
    ss = seed_sequence(cfg.seed, "clutter")
    rng = np.random.default_rng(ss)
    gen = torch.Generator().manual_seed(int(ss.generate_state(1)[0]))
    base = Augmenter(replace(a, backgrounds="mixed" if _has_hdris() else "procedural")).background(
        a.clutter_images, a.clutter_size, gen).permute(0, 2, 3, 1).numpy()
    casters = [MeshRaycaster(load_mesh(ds.model_path(o))) for o in ids]
    imgs = clutter_images(casters, a.clutter_images, a.clutter_size, 0.5 * (synth.fx + synth.fy),
                          tuple(cfg.depth_mm), rng, base, tuple(a.clutter_objects), progress)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(cache) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, images=imgs)
    return clutter_tensor(imgs)


def _has_hdris() -> bool:
    from ..render.recipes import bundled_hdris

    return bool(bundled_hdris())


def train_pose(cfg: PoseTrainConfig, dataset: str | Path, out_dir: str | Path,
               train_dataset: str | Path | None = None, train_split: str = "train_pbr",
               train_scenes: list[int] | None = None, resume: bool = True, progress: bool = True,
               after_step=None) -> Path:
    """Train (or fine-tune, with cfg.init_checkpoint) on ``cfg.num_synth`` ray-cast crops per object
    of ``dataset``'s CAD models (camera from the dataset, views and distances from ``cfg``; cached
    in OUT), ``cfg.num_textured`` of each of ``cfg.textured_models`` (the same objects in another look),
    ``cfg.crops_per_instance`` crops of each instance of ``cfg.scenes.frames`` Blender
    scene renders of the objects together (cached by their job, :mod:`texpose.pose.scenes`) and of
    each GT instance of ``train_dataset``.
    Returns OUT/checkpoint.pt. A fine-tune takes the network layout from its checkpoint. ``after_step``:
    called as after_step(trainer) after each step, outside the timed part (a learning curve)."""
    from .bop_source import bop_crops
    from .train import PoseTrainer, load_checkpoint

    check_device(cfg.device)  # before minutes of ray casting
    ds = BopDataset(dataset)
    out = Path(out_dir)
    if cfg.init_checkpoint:
        mc = dict(load_checkpoint(cfg.init_checkpoint)["model_config"])
        mc["blocks"] = tuple(mc["blocks"])
        cfg = replace(cfg, model=PoseModelConfig(**mc))  # the caller's config stays as it was
    S = cfg.model.input_size
    objs, casters = load_objects(ds, list(cfg.obj_ids))
    synth = training_synth_config(ds, cfg)
    rng = np.random.default_rng(cfg.seed)
    banks = []
    if cfg.num_synth > 0:
        cache = out / synth_cache_name(S, cfg)
        if resume and cache.is_file():
            banks.append(CropBank.load(cache))
        else:
            workers = cfg.workers or len(os.sched_getaffinity(0))
            sb = synth_bank([c.mesh for c in casters], [o.syms for o in objs], cfg.num_synth, S, cfg.seed, synth,
                            workers, progress)
            sb.save(cache)
            banks.append(sb)
    if cfg.textured_models and cfg.num_textured > 0:
        banks.append(textured_bank(cfg, ds, objs, [c.mesh for c in casters], synth, out, resume,
                                   cfg.workers or len(os.sched_getaffinity(0)), progress))
    if cfg.scenes.frames > 0:
        from .scenes import render_scenes

        root = render_scenes(ds, list(cfg.obj_ids), cfg.scenes, cfg.depth_mm, cfg.seed, out, cfg.threads, progress)
        sds = BopDataset(root)
        banks.append(bop_crops(sds, sds.scene_ids("train_pbr"), objs, casters, S, rng, "train_pbr",
                               cfg.crops_per_instance, zoom_shift=cfg.zoom_shift, zoom_scale=cfg.zoom_scale,
                               pad_scale=cfg.model.pad_scale, progress=progress))
    if train_dataset is not None:
        tds = BopDataset(train_dataset)
        scenes = train_scenes or tds.scene_ids(train_split)
        banks.append(bop_crops(tds, scenes, objs, casters, S, rng, train_split, cfg.crops_per_instance,
                               zoom_shift=cfg.zoom_shift, zoom_scale=cfg.zoom_scale, pad_scale=cfg.model.pad_scale,
                               progress=progress))
    if not banks:
        raise DataError("no training data: give a train dataset, num_synth > 0 or textured_models")
    stream = None
    if cfg.refresh_workers > 0 and cfg.num_synth > 0:
        from .synth import CropStream

        stream = CropStream([c.mesh for c in casters], [o.syms for o in objs], cfg.num_synth, S, cfg.seed, synth,
                            cfg.refresh_workers)
    try:
        # a folder of photos (background_dir) wins over the clutter
        clutter = (clutter_backgrounds(ds, cfg, synth, out, resume, progress)
                   if cfg.augment.backgrounds == "clutter" and not cfg.augment.background_dir else None)
        trainer = PoseTrainer(cfg, objs, CropBank.concat(banks), out, resume=resume, progress=progress, stream=stream,
                              clutter=clutter)
        trainer.after_step = after_step
    except BaseException:
        if stream is not None:
            stream.close()
        raise
    return trainer.train()
