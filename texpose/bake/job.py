"""Learn an object's texture from a BOP scene and bake it into a textured mesh.

This is what ``scripts/bake_texture.py --dataset ...`` runs: initial poses (a
scene_gt-style JSON or a results CSV) and optional visible masks -> texture field
(geometric pretraining + E_tex, or a given checkpoint) -> UV atlas -> OBJ/MTL/PNG,
GLB, BOP PLY, vertex-coloured PLY, models_info.json, report.json and previews.
Ground-truth poses are never read unless the user passes no ``poses`` at all, in
which case the scene's scene_gt.json *is* the pose source and the report says so.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.bop import BopDataset
from ..data.io import DataError, write_image, write_json
from ..geometry.mesh import Mesh, load_mesh
from ..geometry.raycast import MeshRaycaster
from ..runinfo import to_jsonable, write_run_info
from .bake import BakeConfig, BakeError, BakeResult, bake_field
from .query import NormalViewQuery, ViewAveragedQuery
from .views import TrainingView, coverage_from_views

log = logging.getLogger(__name__)


@dataclass
class LearnBakeConfig:
    """Everything ``scripts/bake_texture.py --dataset`` needs (see its --help)."""

    dataset: str
    scene_id: int
    obj_id: int
    out: str
    split: str = "test"
    poses: str | None = None            # scene_gt-style JSON or results CSV; None: the scene's GT
    masks: str | None = None            # folder of mask_visib-style PNGs; None: CAD silhouettes
    images: list[int] | None = None     # None: every image with a pose
    field: str | None = None            # reuse a trained texture.pt
    resolution: int | None = None       # None: from the training views' pixel footprint
    view_dirs: str = "normal"           # 'normal' or 'views' (averaged over views that saw a point)
    lighting: str | int | None = None   # static branch lighting code: None = mean
    # 'render': volume-render the static branch along the view ray through each texel's
    # surface point (what the field's images show); 'point': the head at the point only
    radiance: str = "render"
    pretrain_iters: int = 1000
    iters: int = 1000
    crop_size: int = 128
    batch_images: int = 8
    geo_width: int = 128
    head_width: int = 128
    use_adv: bool = True
    use_reg: bool = True
    texture_encoding: str = "pe+hashgrid"
    static_view_dirs: bool = False      # True: the static head sees the view direction (paper)
    static_colour: str = "surface"      # CAD-hit rays take the head at their hit point; 'volume': NeRF
    vgg19_weights: str | None = None
    bf16: bool | None = None            # bf16 autocast; None: where it runs natively (AVX512-BF16 / AMX, CUDA)
    device: str = "cpu"
    seed: int = 0
    resume: bool = True
    preview_views: int = 4


def field_radiance(field, radiance: str = "render", lighting: str | int | None = None):
    """(points_m, view_dirs_m) -> RGB query of a texture field (see LearnBakeConfig.radiance)."""
    from ..texture.renders import surface_radiance

    if radiance == "render":
        return lambda p, d: surface_radiance(field, p, d, lighting=lighting)
    if radiance == "point":
        return lambda p, d: field.query_static(p, d, lighting=lighting)
    raise ValueError(f"radiance must be 'render' or 'point', got {radiance!r}")


@dataclass
class LearnBakeResult:
    bake: BakeResult
    report: dict
    field: object
    dataset: object  # texpose.texture.data.TextureDataset


def _load_masks(cfg: LearnBakeConfig, im_ids: list[int], index: dict[int, int]) -> dict[int, np.ndarray]:
    from ..texture.data import find_mask

    masks = {}
    for im in im_ids:
        m = find_mask(cfg.masks, im, index.get(im))
        if not m.any():
            log.warning("%s: the mask of image %d is empty: image skipped", cfg.masks, im)
            continue
        masks[im] = m
    if not masks:
        raise DataError(f"{cfg.masks}: every mask of object {cfg.obj_id} is empty")
    return masks


def _train_field(cfg: LearnBakeConfig, ds, out: Path):
    from ..texture.field import FieldConfig, load_texture_field
    from ..texture.trainer import PretrainConfig, TextureConfig, TextureTrainer, pretrain_geometry

    if cfg.field:
        log.info("using the trained field %s", cfg.field)
        return load_texture_field(cfg.field, cfg.device), None
    fdir = out / "field"
    fcfg = FieldConfig(geo_width=cfg.geo_width, head_width=cfg.head_width)
    pre = pretrain_geometry(ds.mesh, PretrainConfig(iters=cfg.pretrain_iters, field=fcfg, device=cfg.device,
                                                    bf16=cfg.bf16, seed=cfg.seed), fdir, resume=cfg.resume)
    tr = TextureTrainer(pre, ds, TextureConfig(iters=cfg.iters, batch_images=cfg.batch_images,
                                               use_adv=cfg.use_adv, use_reg=cfg.use_reg,
                                               texture_encoding=cfg.texture_encoding,
                                               static_view_dirs=cfg.static_view_dirs,
                                               static_colour=cfg.static_colour,
                                               vgg19_weights=cfg.vgg19_weights, device=cfg.device,
                                               bf16=cfg.bf16, seed=cfg.seed), fdir)
    tr.train(resume=cfg.resume)
    return tr.field.eval(), tr


def check_not_blank(atlas: np.ndarray, where: Path) -> None:
    """A baked atlas that is all one colour (black, usually) means the field learned nothing."""
    a = np.asarray(atlas, dtype=np.float32) / (255.0 if atlas.dtype == np.uint8 else 1.0)
    if a.std() < 2e-3 or a.mean() < 0.01:
        raise BakeError(f"{where}: the baked texture is blank (mean {a.mean():.3f}, std {a.std():.4f}): "
                        f"the field did not learn the object's appearance; check poses and masks")


def render_textured(mesh: Mesh, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
                    caster: MeshRaycaster | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unlit colour (H, W, 3) float32 and silhouette (H, W) of a textured / coloured mesh."""
    gb = (caster or MeshRaycaster(mesh)).render(T_m2c, cam_K, height, width, with_color=True)
    return gb.color, gb.hit


def run_learn_bake(cfg: LearnBakeConfig) -> LearnBakeResult:
    """Learn (or load) the texture field, bake it, export, and write report.json + previews."""
    from ..eval.image_metrics import masked_psnr
    from ..texture.data import TextureDataset, read_initial_poses
    from ..texture.renders import image_grid, render_view

    t_start = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    bop = BopDataset(cfg.dataset)
    scene = bop.scene(cfg.scene_id, cfg.split)
    pose_src = cfg.poses
    if pose_src is None:
        pose_src = str(scene.path / "scene_gt.json")
        log.warning("no --poses given: the scene's ground-truth poses (%s) are the initial poses", pose_src)
    poses, index = read_initial_poses(pose_src, cfg.obj_id, cfg.scene_id)
    im_ids = sorted(poses) if cfg.images is None else list(cfg.images)
    missing = [im for im in im_ids if im not in poses]
    if missing:
        raise DataError(f"{pose_src}: no pose of object {cfg.obj_id} for images {missing[:10]}")
    for im in im_ids:
        scene.rgb_path(im)  # a clear error for a missing image before any training
    masks = _load_masks(cfg, im_ids, index) if cfg.masks else None
    if masks is not None:
        im_ids = [im for im in im_ids if im in masks]
    try:
        ds = TextureDataset.from_bop(cfg.dataset, cfg.scene_id, cfg.obj_id, poses, split=cfg.split, masks=masks,
                                     crop_size=cfg.crop_size, im_ids=im_ids, progress=True)
    except DataError as e:
        if "no training views" not in str(e):  # from_bop skips (and logs) every out-of-view image
            raise
        raise DataError(f"{pose_src}: object {cfg.obj_id} is out of view in every image at these poses") from None
    write_run_info(out, "bake_texture", cfg, cfg.seed,
                   extra={"initial_poses": pose_src, "n_views": len(ds), "im_ids": [v.im_id for v in ds.views]})
    field, _ = _train_field(cfg, ds, out)

    # bake: coverage from the training crops (initial poses, eroded masks)
    views = [TrainingView(v.T_m2c, v.K_crop, ds.crop_size, ds.crop_size, v.mask) for v in ds.views]
    cov = coverage_from_views(ds.mesh, views)
    fn = field_radiance(field, cfg.radiance, cfg.lighting)
    query = NormalViewQuery(fn) if cfg.view_dirs == "normal" else ViewAveragedQuery(fn, cov)
    res = bake_field(ds.mesh, query, BakeConfig(resolution=cfg.resolution), out, cfg.obj_id,
                     coverage=cov, views=views)
    check_not_blank(res.baked.textured.texture, out)

    # report: colour agreement with the real crops inside the masks (training views)
    baked = load_mesh(out / f"obj_{cfg.obj_id:06d}.ply")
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
    report = {
        "obj_id": cfg.obj_id, "scene_id": cfg.scene_id, "initial_poses": pose_src,
        "masks": cfg.masks or "CAD silhouette at the initial pose", "n_views": len(ds),
        "atlas_resolution": int(res.baked.textured.texture.shape[0]),
        "psnr_train_views_db": {k: float(np.mean(v)) if v else None for k, v in psnr.items()},
        "psnr_note": "masked PSNR against the real training crops at the initial poses (not held out); "
                     "baked_vs_field: unlit render of the baked atlas against the field's volume render",
        "bake_timings_s": res.timings, "bake_stats": res.stats,
        "files": {k: [str(p) for p in v] for k, v in res.files.items()},
        "total_seconds": time.perf_counter() - t_start, "config": to_jsonable(cfg),
    }
    write_json(out / "report.json", report)
    return LearnBakeResult(res, report, field, ds)

