"""Learn an object's texture from a BOP scene and bake it into a textured mesh.

This is what ``texpose bake --dataset ...`` (``scripts/bake_texture.py``), the demo and the
loop's texture stage run: initial poses (a scene_gt-style JSON or a results CSV) and
optional visible masks -> texture field (geometric pretraining + E_tex, or a given
checkpoint) -> UV atlas -> OBJ/MTL/PNG, GLB, BOP PLY, vertex-coloured PLY, models_info.json,
report.json and previews. Ground-truth poses are never read unless the user passes no
``poses`` at all, in which case the scene's scene_gt.json *is* the pose source and the report
says so.

Masks (:func:`default_masks`): the user's ``masks`` when given; else, where the pose source holds
other objects of the same images (every other instance of a scene_gt-style JSON, the best estimate of
each other object of a results CSV), the target's visible mask, z-buffered from every known object at
those poses (what ``texpose gt-masks`` computes), so that what stands in front of the object is not
learned as its texture; else the CAD silhouette at each pose, and the report says that occluders may
then be learned as texture.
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
    masks: str | None = None            # folder of mask_visib-style PNGs; None: visible masks z-buffered
                                        # from the other objects of the pose source, else CAD silhouettes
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


SILHOUETTE_WARNING = ("masks: the CAD silhouette at each pose; whatever stands in front of the object in a photo "
                      "is learned as its texture: give --masks (texpose gt-masks) or the other objects' poses "
                      "(a scene_gt-style --poses, or a results CSV, holding every object of the images)")


@dataclass
class MaskSource:
    """Where the training masks came from (report.json's ``masks``, ``mask_source``, ...)."""

    kind: str                           # 'given', 'visible' or 'CAD silhouette'
    what: str                           # report.json's "masks"
    other_obj_ids: list[int] = dataclasses.field(default_factory=list)
    views_occluded: int = 0             # views where a known object hides part of the target
    hidden_fraction: float = 0.0        # mean share of the target's silhouette they hide, over the views
    hidden: dict[int, float] = dataclasses.field(default_factory=dict)  # that share per image in view
    warning: str | None = None
    note: str | None = None

    def report(self) -> dict:
        return {"masks": self.what, "mask_source": self.kind, "mask_other_objects": len(self.other_obj_ids),
                "mask_other_obj_ids": self.other_obj_ids, "mask_views_occluded": self.views_occluded,
                "mask_hidden_fraction": self.hidden_fraction, "masks_warning": self.warning,
                "masks_note": self.note}


def other_poses(pose_src: str | Path, obj_id: int, scene_id: int, index: dict[int, int]
                ) -> dict[int, list[tuple[int, np.ndarray]]]:
    """The poses of the other objects of each image in the pose source: {im_id: [(obj_id, T_m2c)]}.

    A scene_gt-style JSON: every instance but the target's (``index``: its position in the list, as
    :func:`~texpose.texture.data.read_initial_poses` picked it; other instances of the same object
    count). A results CSV: the highest-scoring estimate of each other object per image of the scene (the
    target's other estimates are alternatives of one instance, not other objects)."""
    from ..data.bop import read_scene_gt
    from ..data.results import read_results

    path = Path(pose_src)
    out: dict[int, list[tuple[int, np.ndarray]]] = {}
    if path.suffix.lower() == ".json":
        for im, lst in read_scene_gt(path).items():
            out[im] = [(g.obj_id, g.T_m2c) for k, g in enumerate(lst) if k != index.get(im)]
    else:
        best: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
        for e in read_results(path):
            if e.obj_id == obj_id or e.scene_id != scene_id:
                continue
            key = (e.im_id, e.obj_id)
            if key not in best or e.score > best[key][0]:
                best[key] = (e.score, e.T_m2c)
        for (im, oid), (_, T) in sorted(best.items()):
            out.setdefault(im, []).append((oid, T))
    return {im: v for im, v in out.items() if v}


def visible_masks(dataset: BopDataset, scene, obj_id: int, poses: dict[int, np.ndarray],
                  others: dict[int, list[tuple[int, np.ndarray]]], im_ids: list[int]
                  ) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """The target's visible mask per image, z-buffered from it and the other known objects at their poses
    (:func:`texpose.data.gt_masks.compute_image_masks`, a ray caster per model of the dataset's models/),
    and the share of its silhouette the others hide per image where it is in view."""
    from tqdm import tqdm

    from ..data.gt_masks import compute_image_masks

    casters: dict[int, MeshRaycaster] = {}

    def caster(oid: int) -> MeshRaycaster:
        if oid not in casters:
            casters[oid] = MeshRaycaster(load_mesh(dataset.model_path(oid)))
        return casters[oid]

    masks, hidden = {}, {}
    for im in tqdm(im_ids, desc="visible masks", leave=False):
        H, W = scene.rgb(im).shape[:2]
        oth = others.get(im, [])
        ids = [obj_id] + [o for o, _ in oth]
        for o in ids:
            caster(o)
        r = compute_image_masks(casters, ids, [poses[im]] + [T for _, T in oth], scene.camera(im).cam_K, H, W)[0]
        masks[im] = r.mask_visib
        n_all = int(r.mask.sum())
        if n_all:  # out of view: no share (TextureDataset.from_bop skips the image)
            hidden[im] = float(1.0 - r.mask_visib.sum() / n_all)
    return masks, hidden


def default_masks(inp: BakeInputs, dataset: BopDataset, scene, pose_src: str, poses: dict[int, np.ndarray],
                  index: dict[int, int], im_ids: list[int]) -> tuple[dict[int, np.ndarray] | None, MaskSource]:
    """The training masks where the user gave none: the visible masks z-buffered from every object of the pose
    source where it holds others of these images, else None (the CAD silhouettes), and what the report says."""
    others = {im: v for im, v in other_poses(pose_src, inp.obj_id, inp.scene_id, index).items() if im in im_ids}
    if not others:
        log.warning("%s holds no other object of these images: %s", pose_src, SILHOUETTE_WARNING)
        return None, MaskSource("CAD silhouette", "CAD silhouette at the initial pose", warning=SILHOUETTE_WARNING)
    no_model = sorted({o for v in others.values() for o, _ in v
                       if not (dataset.models_dir / f"obj_{o:06d}.ply").is_file()})
    if no_model:
        log.warning("%s: no model of the objects %s in %s: they are left out of the visible masks", pose_src,
                    no_model, dataset.models_dir)
        others = {im: w for im, v in others.items() if (w := [(o, T) for o, T in v if o not in no_model])}
    if not others:
        log.warning("%s holds no other object of these images with a model: %s", pose_src, SILHOUETTE_WARNING)
        return None, MaskSource("CAD silhouette", "CAD silhouette at the initial pose", warning=SILHOUETTE_WARNING,
                                note=f"objects without a model in {dataset.models_dir}: {no_model}")
    oids = sorted({o for v in others.values() for o, _ in v})
    log.info("masks: the visible masks of object %d, z-buffered from the poses of %d other object(s) %s in %s",
             inp.obj_id, len(oids), oids, pose_src)
    masks, hidden = visible_masks(dataset, scene, inp.obj_id, poses, others, im_ids)
    occl = [im for im, h in hidden.items() if h > 0]
    src = MaskSource(
        "visible", f"visible: z-buffered from {len(oids) + 1} known objects (object {inp.obj_id} and the other "
                   f"objects {oids} at their poses in {pose_src})", oids, len(occl),
        float(np.mean(list(hidden.values()))) if hidden else 0.0, hidden,
        note=f"the masks leave out what the {len(oids)} other known object(s) hide ({len(occl)} of {len(im_ids)} "
             f"views); an occluder whose pose is not in {Path(pose_src).name} is still learned as texture "
             f"(--masks: masks from the photos)"
             + (f"; objects without a model in {dataset.models_dir}, left out: {no_model}" if no_model else ""))
    return masks, src


def load_views(inp: BakeInputs, cfg: LearnBakeConfig):
    """(TextureDataset, pose source, MaskSource) of the inputs; clear errors before any training."""
    from ..texture.data import TextureDataset, read_initial_poses

    dataset = BopDataset(inp.dataset)
    scene = dataset.scene(inp.scene_id, inp.split)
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
    from_poses = inp.masks_from_poses
    if inp.masks:
        masks, src = _load_masks(inp, im_ids, index), MaskSource("given", inp.masks)
    else:
        masks, src = default_masks(inp, dataset, scene, pose_src, poses, index, im_ids)
        from_poses = True  # z-buffered at the initial poses: they follow refined ones, as silhouettes do
        if masks is not None:
            for im in [im for im in im_ids if src.hidden.get(im) == 1.0]:
                log.warning("image %d: object %d is hidden by the other objects at these poses: image skipped",
                            im, inp.obj_id)
                del masks[im]
            if not masks:
                raise DataError(f"{pose_src}: object {inp.obj_id} is hidden by the other objects in every image "
                                f"at these poses")
    if masks is not None:
        im_ids = [im for im in im_ids if im in masks]
    try:
        ds = TextureDataset.from_bop(inp.dataset, inp.scene_id, inp.obj_id, poses, split=inp.split, masks=masks,
                                     crop_size=cfg.texture.crop_size, im_ids=im_ids, progress=True)
    except DataError as e:
        if "no training views" not in str(e):  # from_bop skips (and logs) every out-of-view image
            raise
        raise DataError(f"{pose_src}: object {inp.obj_id} is out of view in every image at these poses") from None
    if masks is not None and from_poses:
        ds.masks_from_poses = True
    return ds, pose_src, src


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
    ds, pose_src, mask_src = load_views(inp, cfg)
    write_run_info(out, "bake_texture", {"inputs": inp, "config": cfg}, cfg.seed,
                   extra={"initial_poses": pose_src, "masks": mask_src.what, "n_views": len(ds),
                          "im_ids": [v.im_id for v in ds.views]})
    t = [time.perf_counter()]
    field, refinement = train_field(inp, cfg, ds, out)
    t.append(time.perf_counter())
    res = bake(cfg, inp.obj_id, field, ds, out, set((refinement or {}).get("dropped_im_ids", [])))
    t.append(time.perf_counter())
    psnr = training_view_psnr(cfg, field, ds, load_mesh(out / f"obj_{inp.obj_id:06d}.ply"), out)
    t.append(time.perf_counter())
    report = {
        "obj_id": inp.obj_id, "scene_id": inp.scene_id, "initial_poses": pose_src,
        **mask_src.report(), "n_views": len(ds),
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
