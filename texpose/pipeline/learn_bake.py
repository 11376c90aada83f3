"""Learn an object's texture from a BOP scene and bake it into a textured mesh.

This is what ``texpose bake --dataset ...`` (``scripts/bake_texture.py``), the demo and the
loop's texture stage run: initial poses (a scene_gt-style JSON or a results CSV) and
optional visible masks -> texture field (geometric pretraining + E_tex, or a given
checkpoint) -> UV atlas -> OBJ/MTL/PNG, GLB, BOP PLY, vertex-coloured PLY, models_info.json,
report.json and previews. Ground-truth poses are never read unless the user passes no
``poses`` at all, in which case the scene's scene_gt.json *is* the pose source and the report
says so.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bake.bake import BakeConfig, BakeResult, bake_field, check_not_blank
from ..bake.query import NormalViewQuery, ViewAveragedQuery
from ..bake.views import TrainingView, coverage_from_views
from ..data.bop import BopDataset
from ..data.io import DataError, write_image, write_json
from ..geometry.mesh import Mesh, load_mesh
from ..geometry.raycast import MeshRaycaster
from ..runinfo import to_jsonable, write_run_info
from ..texture.config import LearnConfig
from .pages import bake_page

log = logging.getLogger(__name__)


@dataclass
class BakeInputs:
    """What to learn from: a BOP scene, an object, its initial poses and masks."""

    dataset: str
    scene_id: int
    obj_id: int
    out: str
    split: str = "test"
    poses: str | None = None            # scene_gt-style JSON or results CSV; None: the scene's GT
    masks: str | None = None            # folder of mask_visib-style PNGs; None: CAD silhouettes
    images: list[int] | None = None     # None: every image with a pose
    field: str | None = None            # bake this trained texture.pt instead of learning
    masks_from_poses: bool = False      # the given masks came from the initial poses (z-buffers): they
                                        # follow refined poses (CAD silhouettes, masks None, always do)


@dataclass
class LearnBakeConfig:
    """How to learn and bake (the dataset mode, the demo and the loop's texture stage)."""

    texture: LearnConfig = dataclasses.field(default_factory=LearnConfig)
    bake: BakeConfig = dataclasses.field(default_factory=BakeConfig)
    view_dirs: str = "normal"           # 'normal' or 'views' (averaged over views that saw a point)
    lighting: str | int | None = None   # static branch lighting code: None = mean
    # 'render': the static branch volume-rendered along the view ray through each texel's
    # surface point (what the field's images show); 'point': the head at the point only
    radiance: str = "render"
    device: str = "cpu"
    seed: int = 0
    resume: bool = True
    preview_views: int = 4


@dataclass
class LearnBakeResult:
    bake: BakeResult
    report: dict
    field: object
    dataset: object  # texpose.texture.data.TextureDataset


def render_textured(mesh: Mesh | None, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
                    caster: MeshRaycaster | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unlit colour (H, W, 3) float32 and silhouette (H, W) of a textured / coloured mesh."""
    gb = (caster or MeshRaycaster(mesh)).render(T_m2c, cam_K, height, width, with_color=True)
    return gb.color, gb.hit


def _load_masks(inp: BakeInputs, im_ids: list[int], index: dict[int, int]) -> dict[int, np.ndarray]:
    from ..texture.data import find_mask

    masks = {}
    for im in im_ids:
        m = find_mask(inp.masks, im, index.get(im))
        if not m.any():
            log.warning("%s: the mask of image %d is empty: image skipped", inp.masks, im)
            continue
        masks[im] = m
    if not masks:
        raise DataError(f"{inp.masks}: every mask of object {inp.obj_id} is empty")
    return masks


def load_views(inp: BakeInputs, cfg: LearnBakeConfig):
    """(TextureDataset, pose source) of the inputs; clear errors before any training."""
    from ..texture.data import TextureDataset, read_initial_poses

    scene = BopDataset(inp.dataset).scene(inp.scene_id, inp.split)
    pose_src = inp.poses
    if pose_src is None:
        pose_src = str(scene.path / "scene_gt.json")
        log.warning("no --poses given: the scene's ground-truth poses (%s) are the initial poses", pose_src)
    poses, index = read_initial_poses(pose_src, inp.obj_id, inp.scene_id)
    im_ids = sorted(poses) if inp.images is None else list(inp.images)
    missing = [im for im in im_ids if im not in poses]
    if missing:
        raise DataError(f"{pose_src}: no pose of object {inp.obj_id} for images {missing[:10]}")
    for im in im_ids:
        scene.rgb_path(im)  # a clear error for a missing image before any training
    masks = _load_masks(inp, im_ids, index) if inp.masks else None
    if masks is not None:
        im_ids = [im for im in im_ids if im in masks]
    try:
        ds = TextureDataset.from_bop(inp.dataset, inp.scene_id, inp.obj_id, poses, split=inp.split, masks=masks,
                                     crop_size=cfg.texture.crop_size, im_ids=im_ids, progress=True)
    except DataError as e:
        if "no training views" not in str(e):  # from_bop skips (and logs) every out-of-view image
            raise
        raise DataError(f"{pose_src}: object {inp.obj_id} is out of view in every image at these poses") from None
    if masks is not None and inp.masks_from_poses:
        ds.masks_from_poses = True
    return ds, pose_src


def train_field(inp: BakeInputs, cfg: LearnBakeConfig, ds, out: Path):
    """The learned field (or the given checkpoint), in eval mode."""
    from ..texture.field import load_texture_field
    from ..texture.trainer import TextureTrainer, pretrain_geometry

    if inp.field:
        log.info("using the trained field %s", inp.field)
        return load_texture_field(inp.field, cfg.device), None
    tex = cfg.texture.with_run(cfg.device, cfg.seed)
    fdir = out / "field"
    pre = pretrain_geometry(ds.mesh, tex.pretrain, fdir, resume=cfg.resume)
    tr = TextureTrainer(pre, ds, tex.train, fdir)
    tr.train(resume=cfg.resume)
    refinement = None
    if tr.refiner is not None:  # the views take the refined poses: coverage, previews and report follow
        from ..texture.refined import write_refined_poses

        refinement = write_refined_poses(out, tr, inp.obj_id)
    return tr.field.eval(), refinement


def bake(cfg: LearnBakeConfig, obj_id: int, field, ds, out: Path, exclude: set[int] = frozenset()) -> BakeResult:
    """Bake the field into an atlas; coverage from the training crops (their poses, eroded masks),
    without the images in ``exclude`` (views pose refinement dropped)."""
    from ..texture.renders import field_radiance

    views = [TrainingView(v.T_m2c, v.K_crop, ds.crop_size, ds.crop_size, v.mask) for v in ds.views
             if v.im_id not in exclude]
    cov = coverage_from_views(ds.mesh, views)
    fn = field_radiance(field, cfg.radiance, cfg.lighting)
    query = NormalViewQuery(fn) if cfg.view_dirs == "normal" else ViewAveragedQuery(fn, cov)
    res = bake_field(ds.mesh, query, cfg.bake, out, obj_id, coverage=cov, views=views)
    check_not_blank(res.baked.textured.texture, out)
    return res


def training_view_psnr(cfg: LearnBakeConfig, field, ds, baked: Mesh, out: Path) -> dict:
    """Masked PSNR against the real training crops (CAD colours, field, baked atlas, atlas vs field)
    and a preview grid (real | CAD | field | baked) of ``preview_views`` of them."""
    from ..eval.image_metrics import masked_psnr
    from ..texture.renders import image_grid, render_view

    bcaster = MeshRaycaster(baked)
    rng = np.random.default_rng(cfg.seed)
    pick = sorted(rng.choice(len(ds), min(cfg.preview_views, len(ds)), replace=False))
    psnr = {"cad": [], "field": [], "baked": [], "baked_vs_field": []}
    rows = []
    for k, v in enumerate(ds.views):
        S = ds.crop_size
        cad_rgb, _ = render_textured(ds.mesh, v.T_m2c, v.K_crop, S, S, ds.caster)
        b_rgb, b_hit = render_textured(baked, v.T_m2c, v.K_crop, S, S, bcaster)
        m = v.mask & b_hit
        if m.sum() < 20:
            continue
        psnr["cad"].append(masked_psnr(cad_rgb, v.rgb, m))
        psnr["baked"].append(masked_psnr(b_rgb, v.rgb, m))
        if k in pick:
            fr = render_view(field, ds.caster, v.T_m2c, v.cam_K, 0, 0, crop=v.crop, lighting=cfg.lighting)
            psnr["field"].append(masked_psnr(fr.rgb, v.rgb, m))
            # the bake itself: atlas render against the field's own volume render
            mf = m & (fr.mask > 0.5)
            if mf.sum() >= 20:  # an untrained field can be transparent
                psnr["baked_vs_field"].append(masked_psnr(b_rgb, fr.rgb, mf))
            rows.append([v.rgb, cad_rgb, fr.rgb, b_rgb])
    if rows:
        write_image(out / "preview_real_cad_field_baked.png", image_grid(rows))
    return {k: float(np.mean(v)) if v else None for k, v in psnr.items()}


def _refinement_summary(rep: dict | None, out: Path) -> dict:
    """report.json's part of the pose refinement (the per-view list is in pose_refinement.json)."""
    if rep is None:
        return {"enabled": False}
    return {"enabled": True, "median_rot_deg": rep["median_rot_deg"], "median_trans_mm": rep["median_trans_mm"],
            "dropped_im_ids": rep["dropped_im_ids"], "kept_initial_im_ids": rep.get("kept_initial_im_ids", []),
            "dropped": {str(v["im_id"]): v["why"] for v in rep["views"] if v["dropped"]},
            "corrections": [{"im_id": v["im_id"], "rot_deg": round(v["rot_deg"], 3), "trans_mm": round(v["trans_mm"], 3)}
                            for v in rep["views"]],
            "poses": str(out / "poses_refined.json")}


def run_learn_bake(inp: BakeInputs, cfg: LearnBakeConfig) -> LearnBakeResult:
    """Learn (or load) the texture field, bake it, export, and write report.json + previews."""
    t_start = time.perf_counter()
    out = Path(inp.out)
    out.mkdir(parents=True, exist_ok=True)
    ds, pose_src = load_views(inp, cfg)
    write_run_info(out, "bake_texture", {"inputs": inp, "config": cfg}, cfg.seed,
                   extra={"initial_poses": pose_src, "n_views": len(ds), "im_ids": [v.im_id for v in ds.views]})
    t = [time.perf_counter()]
    field, refinement = train_field(inp, cfg, ds, out)
    t.append(time.perf_counter())
    res = bake(cfg, inp.obj_id, field, ds, out, set((refinement or {}).get("dropped_im_ids", [])))
    t.append(time.perf_counter())
    psnr = training_view_psnr(cfg, field, ds, load_mesh(out / f"obj_{inp.obj_id:06d}.ply"), out)
    t.append(time.perf_counter())
    report = {
        "obj_id": inp.obj_id, "scene_id": inp.scene_id, "initial_poses": pose_src,
        "masks": inp.masks or "CAD silhouette at the initial pose", "n_views": len(ds),
        "pose_refinement": _refinement_summary(refinement, out),
        "atlas_resolution": int(res.baked.textured.texture.shape[0]),
        "psnr_train_views_db": psnr,
        "psnr_note": "masked PSNR against the real training crops at the initial poses (not held out); "
                     "baked_vs_field: unlit render of the baked atlas against the field's volume render",
        "bake_timings_s": res.timings, "bake_stats": res.stats,
        "files": {k: [str(p) for p in v] for k, v in res.files.items()},
        "total_seconds": time.perf_counter() - t_start, "config": to_jsonable({"inputs": inp, "config": cfg}),
        "seconds": {"load_views": t[0] - t_start, "learn_texture": t[1] - t[0], "bake": t[2] - t[1],
                    "training_view_psnr": t[3] - t[2]},
    }
    write_json(out / "report.json", report)
    bake_page(out, report)
    return LearnBakeResult(res, report, field, ds)
