"""The TexPose self-supervision loop (paper sections 3.2 and 4) as cached stages.

OUT/
  cad_render/obj_KKKKKK/     (1) Blender views of the CAD model with its own colours (random views, exact labels)
  pretrain/                  (1) f_theta on them + ray-cast crops of the CAD models (or the given checkpoint)
  loopK/labels/              (2) predicted poses + visible masks on the train images (jittered GT boxes);
                                 scheme 'gt': the GT poses + z-buffered GT masks (upper bound, the ONLY
                                 place ground truth feeds training)
  loopK/pseudo/              (pseudo) render-and-compare refined poses (silhouette IoU vs predicted mask)
  loopK/texture/obj_KKKKKK/  (3) texture learned from the labels and baked (textured BOP PLY, OBJ, GLB)
  loopK/render/obj_KKKKKK/   (4) N' Blender views of the baked model, poses matched to the labels (exact labels)
  loopK/finetune/            (5) f_theta fine-tuned on them (pseudo: on the real crops with pseudo labels)
  eval/syn, eval/selfsup/    (6) predictions on the test images before (1) and after (5), evaluated; with
                                 depth_calibration also each model's label-free depth factor, fitted on
                                 its predictions on the train images (calibration.json), and the test
                                 estimates scaled by it (metrics "calibrated", results_*_calibrated.csv)
  report/                    metrics.json, results_*.csv, recall curves and overlays, copied to OUT/
  timings.json               wall time per stage

Every stage's key (config subset + upstream stage hashes) is hashed into its done marker
(:mod:`texpose.pipeline.stages`): a current stage is skipped, a changed one re-run, a killed
run resumes.
"""
from __future__ import annotations

import logging
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..data.bop import BopDataset, GTPose, write_scene_gt
from ..data.io import DataError, read_json, read_mask, write_image, write_json
from ..data.results import PoseEstimate, read_results, write_results
from ..runinfo import set_threads, to_jsonable, write_run_info
from .config import SelfSupConfig
from .stages import StageRunner, file_hash, key_hash

log = logging.getLogger(__name__)

METRICS = ("add_s_recall", "proj2d_recall", "cm5deg5_recall", "auc_add_s")


def _threads(n: int | None) -> None:
    set_threads(n)
    if n is not None:
        os.environ["OMP_NUM_THREADS"] = str(n)


# ---------------------------------------------------------------- (1) pretraining
def _pose_train_config(cfg: SelfSupConfig, minutes, iterations, num_synth):
    from ..pose.config import PoseModelConfig, PoseTrainConfig

    model = PoseModelConfig(input_size=cfg.input_size, width=cfg.width, num_objects=len(cfg.obj_ids),
                            patch_pnp=cfg.patch_pnp)
    return PoseTrainConfig(obj_ids=list(cfg.obj_ids), model=model, batch_size=cfg.batch_size, minutes=minutes,
                           iterations=iterations, device=cfg.device, seed=cfg.seed, threads=cfg.threads,
                           num_synth=num_synth)


def _synth(cfg: SelfSupConfig, ds: BopDataset):
    from ..pose.run import synth_config_for

    return synth_config_for(ds, views=cfg.views, depth_mm=tuple(cfg.depth_mm))


def cad_render_job(cfg: SelfSupConfig, ds: BopDataset, oid: int, d: Path):
    """Blender views of the CAD model with its own colours for pretraining (the paper's synthetic
    data): random views over the upper hemisphere at the LM-O distances; camera, crops, recipe and
    render settings as the loop's own renders (:func:`render_job`)."""
    from ..render.spec import MaterialSpec, ObjectSpec, PoseSource, RandomViews

    lo = -10.0 if cfg.views == "upper" else -89.0
    views = RandomViews(distance_mm=tuple(cfg.depth_mm), elevation_deg=(lo, 89.0), inplane_deg=(-45.0, 45.0))
    return replace(render_job(cfg, ds, oid, str(ds.model_path(oid)), None, 0, d),
                   objects=[ObjectSpec(path=str(ds.model_path(oid)), obj_id=oid, material=MaterialSpec(kind="mesh"))],
                   num_frames=cfg.pretrain_renders, seed=cfg.seed + 500 + oid,
                   pose=PoseSource(kind="random", random=views))


def stage_pretrain(cfg: SelfSupConfig, ds: BopDataset, renders: dict[int, dict], d: Path) -> dict:
    from ..pose.run import train_pose

    tc = _pose_train_config(cfg, cfg.pretrain_minutes, cfg.pretrain_iterations, cfg.synth_crops)
    data, scenes = _render_dataset(_chunks(renders), d / "data") if renders else (None, None)
    ck = train_pose(tc, ds.root, d, _synth(cfg, ds), data, "train_pbr", scenes, cfg.finetune_crops_per_instance,
                    resume=True, progress=cfg.progress)
    return {"checkpoint": str(ck), "synth_cache": str(next(d.glob("synth_crops_*.npz"), ""))}


def stage_given_model(cfg: SelfSupConfig, d: Path) -> dict:
    from ..pose.train import load_checkpoint

    ck = load_checkpoint(cfg.pose_model)
    if list(ck["obj_ids"]) != list(cfg.obj_ids):
        raise DataError(f"{cfg.pose_model}: the checkpoint knows objects {ck['obj_ids']}, the run asks for "
                        f"{list(cfg.obj_ids)} (same ids in the same order)")
    # the ray-cast crops it was trained on, when they lie beside it (a pretrain/ folder of this pipeline)
    cache = next(Path(cfg.pose_model).resolve().parent.glob("synth_crops_*.npz"), None)
    return {"checkpoint": str(Path(cfg.pose_model).resolve()), "synth_cache": str(cache or ""), "given": True}


# ---------------------------------------------------------------- (2) labels of the train images
def _write_labels(d: Path, sid: int, per_obj: dict[int, list[tuple[int, np.ndarray, float, np.ndarray]]],
                  source: str) -> dict:
    """Per object: OBJ/poses.csv (BOP results) and OBJ/masks/{im:06d}.png."""
    out = {}
    for oid, items in per_obj.items():
        od = d / f"obj_{oid:06d}"
        ests = []
        for im, T, score, mask in items:
            if not mask.any():
                log.warning("object %d image %d: empty mask, image dropped", oid, im)
                continue
            write_image(od / "masks" / f"{im:06d}.png", mask.astype(np.uint8) * 255)
            ests.append(PoseEstimate(sid, im, oid, float(score), T))
        write_results(od / "poses.csv", ests)
        out[str(oid)] = {"poses": str(od / "poses.csv"), "masks": str(od / "masks"), "n": len(ests),
                         "im_ids": sorted(e.im_id for e in ests)}
    return {"source": source, "per_object": out}


def stage_predict_labels(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, d: Path) -> dict:
    """Predicted poses and masks on the train images: boxes from the GT amodal boxes with the
    fixed jitter (as every benchmark method gets), nothing else of the labels is read."""
    from ..pose.predict import estimates_with_boxes, predict_dataset

    pred = d / "pred"
    path = predict_dataset(checkpoint, ds, [cfg.scene_id], pred, cfg.split, None, list(cfg.train_images),
                           list(cfg.obj_ids), cfg.box_seed, cfg.device, cfg.pose_mode, progress=cfg.progress)
    best: dict[tuple[int, int], tuple] = {}
    for e, _, mask_file in estimates_with_boxes(path, pred / f"{cfg.scene_id:06d}" / "mask_visib_index.json"):
        key = (e.im_id, e.obj_id)
        if key not in best or e.score > best[key][2]:
            best[key] = (e.im_id, e.T_m2c, e.score, read_mask(mask_file))
    per_obj = {oid: [v for (im, o), v in sorted(best.items()) if o == oid] for oid in cfg.obj_ids}
    res = _write_labels(d, cfg.scene_id, per_obj, "predicted by f_theta (no labels read)")
    res["results"] = str(path)
    return res


def stage_gt_labels(cfg: SelfSupConfig, ds: BopDataset, d: Path) -> dict:
    """UPPER BOUND ONLY (scheme 'gt'): ground-truth poses and z-buffered GT visible masks of the
    train images. This is the only place ground truth feeds training."""
    from ..data.gt_masks import compute_image_masks
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster

    scene = ds.scene(cfg.scene_id, cfg.split)
    H, W = ds.camera.height, ds.camera.width
    casters: dict[int, MeshRaycaster] = {}
    per_obj: dict[int, list] = {oid: [] for oid in cfg.obj_ids}
    for im in cfg.train_images:
        gts = scene.gt.get(im, [])
        for g in gts:
            if g.obj_id not in casters:
                casters[g.obj_id] = MeshRaycaster(load_mesh(ds.model_path(g.obj_id)))
        res = compute_image_masks(casters, [g.obj_id for g in gts], [g.T_m2c for g in gts],
                                  scene.camera(im).cam_K, H, W)
        for g, r in zip(gts, res):
            if g.obj_id in per_obj and not any(x[0] == im for x in per_obj[g.obj_id]):
                per_obj[g.obj_id].append((im, g.T_m2c, 1.0, r.mask_visib))
    return _write_labels(d, cfg.scene_id, per_obj, "GROUND TRUTH (upper bound; scheme 'gt')")


def stage_pseudo(cfg: SelfSupConfig, ds: BopDataset, labels: dict, d: Path) -> dict:
    """Render-and-compare refinement of the predicted poses (silhouette IoU vs the predicted mask)."""
    from tqdm import tqdm

    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from .refine import RefineConfig, refine_pose

    scene = ds.scene(cfg.scene_id, cfg.split)
    rc = RefineConfig(max_evals=cfg.pseudo_evals, scale=cfg.pseudo_scale)
    per_obj, stats = {}, {}
    for oid in cfg.obj_ids:
        lab = labels["per_object"][str(oid)]
        caster = MeshRaycaster(load_mesh(ds.model_path(oid)))
        items, ious = [], []
        ests = read_results(lab["poses"]) if lab["n"] else []
        for e in tqdm(ests, desc=f"pseudo-refine obj {oid}", disable=not cfg.progress, leave=False):
            m = read_mask(Path(lab["masks"]) / f"{e.im_id:06d}.png")
            T, i0, i1 = refine_pose(caster, e.T_m2c, scene.camera(e.im_id).cam_K, m, rc)
            items.append((e.im_id, T, e.score, m))
            ious.append((i0, i1))
        per_obj[oid] = items
        a = np.array(ious).reshape(-1, 2)
        stats[str(oid)] = {"iou_before": float(a[:, 0].mean()) if len(a) else None,
                           "iou_after": float(a[:, 1].mean()) if len(a) else None}
    res = _write_labels(d, cfg.scene_id, per_obj, "pseudo poses: predictions refined by render-and-compare")
    res["refine"] = stats
    return res


# ---------------------------------------------------------------- (3) texture + bake
def stage_texture(cfg: SelfSupConfig, oid: int, lab: dict, d: Path) -> dict:
    from ..bake.job import LearnBakeConfig, run_learn_bake

    if lab["n"] == 0:
        raise DataError(f"object {oid}: no train image with a pose and a non-empty mask to learn the texture from")
    lc = LearnBakeConfig(dataset=cfg.dataset, scene_id=cfg.scene_id, obj_id=oid, out=str(d), split=cfg.split,
                         poses=lab["poses"], masks=lab["masks"], resolution=cfg.bake_resolution,
                         pretrain_iters=cfg.texture_pretrain_iters, iters=cfg.texture_iters,
                         crop_size=cfg.texture_crop_size, batch_images=cfg.texture_batch_images,
                         geo_width=cfg.texture_width, head_width=cfg.texture_width, use_adv=cfg.use_adv,
                         use_reg=cfg.use_reg, device=cfg.device, seed=cfg.seed, resume=True)
    r = run_learn_bake(lc)
    return {"model": str(d / f"obj_{oid:06d}.ply"), "psnr_train_views_db": r.report.get("psnr_train_views_db"),
            "n_views": r.report.get("n_views")}


# ---------------------------------------------------------------- (4) render
def render_job(cfg: SelfSupConfig, ds: BopDataset, oid: int, model: str, poses_csv: str | None, loop: int, d: Path):
    from ..render.spec import (CameraSpec, CropSpec, JobSpec, MaterialSpec, ObjectSpec, PoseSource, RecipeSpec,
                               RenderSettings)

    scene = ds.scene(cfg.scene_id, cfg.split)
    ims = sorted({e.im_id for e in read_results(poses_csv)}) if poses_csv else None
    cam = ds.camera
    if cam is None:
        raise DataError(f"{ds.root / 'camera.json'}: needed for the render resolution")
    if not cam.has_K:
        raise DataError(f"{ds.root / 'camera.json'}: needs fx, fy, cx, cy for the full-image render camera "
                        f"(this dataset has a cam_K per image only)")
    K = cam.K.reshape(-1).tolist()
    return JobSpec(
        objects=[ObjectSpec(path=model, obj_id=oid,
                            material=MaterialSpec(kind="texture", emission=tuple(cfg.render_emission)))],
        out_dir=str(d / "bop"), num_frames=cfg.renders, seed=cfg.seed + 1000 * loop + oid, shards=1, workers=1,
        split="train_pbr",
        pose=PoseSource(kind="match", scene_gt=poses_csv, scene_camera=str(scene.path / "scene_camera.json"),
                        im_ids=ims, rot_deg=cfg.render_rot_deg, lateral_mm=cfg.render_lateral_mm,
                        depth_frac=cfg.render_depth_frac),
        camera=CameraSpec(cam_K=K, width=cam.width, height=cam.height),
        crop=CropSpec(enabled=True, size=cfg.render_size, pad_scale=cfg.render_pad, scale_jitter=0.1,
                      shift_jitter=0.05),
        recipe=RecipeSpec(name=cfg.recipe, images=cfg.backgrounds, params={"occluders": list(cfg.render_occluders)}),
        render=RenderSettings(samples=cfg.render_samples, denoise=cfg.render_denoise, device=cfg.render_device,
                              threads=cfg.threads or 0, coords=False))


def stage_render(cfg: SelfSupConfig, job) -> dict:
    """Run a Blender job (:func:`render_job`, :func:`cad_render_job`); its chunks are BOP scenes."""
    from ..render.runner import run_job

    out = run_job(job, workers=1, threads=cfg.threads, progress=cfg.progress)
    chunks = sorted(p for p in (Path(out) / job.split).iterdir() if p.is_dir())
    return {"bop": str(out), "split": job.split, "chunks": [str(c) for c in chunks], "frames": job.num_frames}


# ---------------------------------------------------------------- (5) fine-tune
def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(Path(src).resolve())


def _finetune(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, d: Path, train_dataset: Path, split: str,
              scenes: list[int], pretrain: dict) -> dict:
    from ..pose.config import fine_tune_config
    from ..pose.run import train_pose
    from ..pose.train import load_checkpoint

    tc = fine_tune_config(_pose_train_config(cfg, cfg.finetune_minutes, cfg.finetune_iterations,
                                             cfg.finetune_synth), checkpoint)
    if cfg.finetune_synth > 0:  # reuse the pretraining crops when they are the same set
        S = load_checkpoint(checkpoint)["model_config"]["input_size"]
        name = f"synth_crops_{S}_{cfg.finetune_synth}_{cfg.views}_s{cfg.seed}.npz"
        src = Path(pretrain.get("synth_cache") or "")
        if src.name == name and src.is_file() and not (d / name).exists():
            _link(src, d / name)
    ck = train_pose(tc, ds.root, d, _synth(cfg, ds), train_dataset, split, scenes,
                    cfg.finetune_crops_per_instance, resume=True, progress=cfg.progress)
    return {"checkpoint": str(ck)}


def _chunks(*renders: dict[int, dict]) -> list[str]:
    """The rendered chunks (BOP scene folders) of render-stage results {obj_id: result}."""
    return [c for r in renders for oid in sorted(r) for c in r[oid]["chunks"]]


def _render_dataset(chunks: list[str], data: Path) -> tuple[Path, list[int]]:
    """A BOP dataset root whose train_pbr scenes link the given rendered chunks, and their ids."""
    for k, c in enumerate(chunks):
        _link(Path(c), data / "train_pbr" / f"{k:06d}")
    return data, list(range(len(chunks)))


def stage_finetune_renders(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, chunks: list[str],
                           pretrain: dict, d: Path) -> dict:
    """Fine-tune on Blender renders (one BOP scene per rendered chunk)."""
    data, scenes = _render_dataset(chunks, d / "data")
    return _finetune(cfg, ds, checkpoint, d, data, "train_pbr", scenes, pretrain)


def stage_finetune_pseudo(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, pseudo: dict, pretrain: dict,
                          d: Path) -> dict:
    """Fine-tune directly on the real train crops with the pseudo poses as labels (no texture):
    a BOP scene of the train images whose scene_gt holds the pseudo poses and whose mask_visib
    holds the predicted masks."""
    scene = ds.scene(cfg.scene_id, cfg.split)
    sd = d / "data" / "pseudo" / f"{cfg.scene_id:06d}"
    sd.mkdir(parents=True, exist_ok=True)
    for name in ("rgb", "gray"):
        if (scene.path / name).is_dir():
            _link(scene.path / name, sd / name)
    _link(scene.path / "scene_camera.json", sd / "scene_camera.json")
    gts: dict[int, list[GTPose]] = {}
    for oid in cfg.obj_ids:
        lab = pseudo["per_object"][str(oid)]
        if not lab["n"]:
            continue
        for e in read_results(lab["poses"]):
            lst = gts.setdefault(e.im_id, [])
            _link(Path(lab["masks"]) / f"{e.im_id:06d}.png", sd / "mask_visib" / f"{e.im_id:06d}_{len(lst):06d}.png")
            lst.append(GTPose(oid, e.T_m2c))
    if not gts:
        raise DataError("pseudo labels: no instance to train on")
    write_scene_gt(sd / "scene_gt.json", gts)
    return _finetune(cfg, ds, checkpoint, d, d / "data", "pseudo", [cfg.scene_id], pretrain)


# ---------------------------------------------------------------- (6) evaluation and report
def stage_eval(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, d: Path) -> dict:
    """Predict on the test images and evaluate; with ``depth_calibration`` also fit the model's
    depth factor on the (unlabelled) train images and evaluate the test estimates scaled by it."""
    from ..eval.evaluate import EvalConfig, evaluate, load_eval_points
    from ..pose.calibrate import fit_depth_calibration
    from ..pose.predict import estimates_with_boxes, predict_dataset

    def predict(ims: list[int], pred: Path) -> Path:
        return predict_dataset(checkpoint, ds, [cfg.scene_id], pred, cfg.split, None, ims, list(cfg.obj_ids),
                               cfg.box_seed, cfg.device, cfg.pose_mode, progress=cfg.progress)

    def scored(ests: list[PoseEstimate], path: Path) -> dict:
        rep = evaluate(ds, ests, EvalConfig(split=cfg.split, scene_ids=[cfg.scene_id],
                                            im_ids=list(cfg.test_images), obj_ids=list(cfg.obj_ids)))
        curves = {str(k): [np.asarray(th).tolist(), np.asarray(r).tolist()] for k, (th, r) in rep.curves.items()}
        return {"results": str(path), "metrics": rep.to_json(), "curves": curves, "table": rep.table()}

    path = predict(list(cfg.test_images), d / "pred")
    ests = read_results(path)
    res = scored(ests, path)
    write_json(d / "metrics.json", res["metrics"])
    if cfg.depth_calibration:
        tr = predict(list(cfg.train_images), d / "calib_pred")  # no labels read: boxes and images only
        pairs = [(e, box) for e, box, _ in
                 estimates_with_boxes(tr, d / "calib_pred" / f"{cfg.scene_id:06d}" / "mask_visib_index.json")]
        scene = ds.scene(cfg.scene_id, cfg.split)
        cal = fit_depth_calibration(pairs, {oid: load_eval_points(ds, oid) for oid in cfg.obj_ids},
                                    {im: scene.camera(im).cam_K for im in cfg.train_images},
                                    cfg.depth_calibration_min_images)
        cal.save(d / "calibration.json")
        fixed, cal_path = cal.apply(ests), d / "pred" / "results_calibrated.csv"
        write_results(cal_path, fixed)
        res["calibrated"] = {**scored(fixed, cal_path), "calibration": cal.to_json()}
        write_json(d / "metrics_calibrated.json", res["calibrated"]["metrics"])
    return res


def _gain(a: dict, b: dict) -> dict:
    return {m: (b[m] - a[m]) if (m in a and m in b) else None for m in METRICS}


def _zoom_on(gts: list, casters: dict, K: np.ndarray, size: int = 256):
    """Square crop (ZoomCrop) around the union of the GT objects' projected boxes, 2x padded;
    the whole frame's centre square when there is none."""
    from ..geometry.camera import ZoomCrop, crop_from_bbox
    from ..pose.synth import projected_bbox

    boxes = np.array([projected_bbox(casters[g.obj_id].mesh, g.T_m2c, K) for g in gts], float).reshape(-1, 4)
    boxes = boxes[boxes[:, 2] > 0]
    if not len(boxes):
        return ZoomCrop(center=(K[0, 2], K[1, 2]), scale=2 * K[1, 2], out_size=size)
    x0, y0 = boxes[:, :2].min(0)
    x1, y1 = (boxes[:, :2] + boxes[:, 2:]).max(0)
    return crop_from_bbox([x0, y0, x1 - x0, y1 - y0], size, pad_scale=2.0)


def stage_report(cfg: SelfSupConfig, ds: BopDataset, ev0: dict, ev1: dict, extra: dict, d: Path,
                 loop_evs: list[dict] | None = None) -> dict:
    """``loop_evs``: with several loops, the evaluation of each loop's model (the last is ``ev1``)."""
    import cv2

    from ..eval.overlay import BLUE, GREEN, RED, pose_overlay, tile
    from ..eval.plots import plot_recall_curves
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster

    out = Path(cfg.out)
    name = {"texpose": "TexPose", "pseudo": "pseudo-pose", "gt": "GT-fed"}[cfg.scheme]
    m0, m1 = ev0["metrics"], ev1["metrics"]
    metrics = {
        "scheme": cfg.scheme, "loops": cfg.loops, "train_images": len(cfg.train_images),
        "test_images": len(cfg.test_images),
        "syn": m0, "selfsup": m1,
        "gain": {"per_object": {k: _gain(m0["per_object"][k], v) for k, v in m1["per_object"].items()
                                if k in m0["per_object"]},
                 "mean": _gain(m0["mean"], m1["mean"])},
        **extra,
    }
    if "calibrated" in ev0 and "calibrated" in ev1:  # each model with its label-free depth factor
        c0, c1 = ev0["calibrated"], ev1["calibrated"]
        metrics["calibrated"] = {
            "syn": c0["metrics"], "selfsup": c1["metrics"],
            "gain": {"per_object": {k: _gain(m0["per_object"][k], v) for k, v in c1["metrics"]["per_object"].items()
                                    if k in m0["per_object"]},
                     "mean": _gain(m0["mean"], c1["metrics"]["mean"])},  # against (a) as it is
            "calibration": {"syn": c0["calibration"], "selfsup": c1["calibration"]}}
        shutil.copyfile(c0["results"], d / "results_syn_calibrated.csv")
        shutil.copyfile(c1["results"], d / "results_selfsup_calibrated.csv")
    if loop_evs:
        metrics["per_loop"] = [{"loop": L, "mean": ev["metrics"]["mean"], "per_object": ev["metrics"]["per_object"]}
                               for L, ev in enumerate(loop_evs, 1)]
    write_json(d / "metrics.json", metrics)
    shutil.copyfile(ev0["results"], d / "results_syn.csv")
    shutil.copyfile(ev1["results"], d / "results_selfsup.csv")
    curves = {}
    for k in m1["per_object"]:
        runs = [("syn", ev0), (name, ev1)] if not loop_evs else \
            [("syn", ev0)] + [(f"{name} loop {L}", ev) for L, ev in enumerate(loop_evs, 1)]
        if "calibrated" in metrics:
            runs.append((f"{name} + depth calibration", ev1["calibrated"]))
        for tag, ev in runs:
            if k in ev["curves"]:
                th, r = ev["curves"][k]
                curves[f"obj {k} {tag}"] = (np.asarray(th), np.asarray(r))
    if curves:
        plot_recall_curves(curves, d / "recall_add_s.png")
    # overlays: GT green, before (synthetic-only) red | after blue
    scene = ds.scene(cfg.scene_id, cfg.split)
    before = read_results(ev0["results"])
    after = read_results(ev1["results"])
    ims = sorted(cfg.test_images)
    pick = [ims[i] for i in np.linspace(0, len(ims) - 1, min(cfg.overlay_frames, len(ims))).round().astype(int)]
    casters = {oid: MeshRaycaster(load_mesh(ds.model_path(oid))) for oid in cfg.obj_ids}
    tiles = []
    for im in dict.fromkeys(pick):
        rgb, K = scene.rgb(im), scene.camera(im).cam_K
        gts = [g for g in scene.gt.get(im, []) if g.obj_id in casters]
        zoom = _zoom_on(gts, casters, K)  # the objects are small in a 640x480 LM-O frame
        row, crops = [], []
        for ests, col, label in ((before, RED, "synthetic-only"), (after, BLUE, f"{name} (loop {cfg.loops})")):
            items = [(casters[g.obj_id], g.T_m2c, GREEN) for g in gts] + \
                [(casters[e.obj_id], e.T_m2c, col) for e in ests if e.im_id == im and e.obj_id in casters]
            img = pose_overlay(rgb, K, items)
            cv2.putText(img, f"im {im}: {label}; GT green", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, col, 2,
                        cv2.LINE_AA)
            row.append(img)
            z = pose_overlay(zoom.warp(rgb), zoom.K(K), items)
            cv2.putText(z, f"im {im}: {label}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv2.LINE_AA)
            crops.append(z)
        write_image(d / "overlays" / f"{im:06d}.png", np.concatenate(row, 1))
        tiles += crops
    if tiles:
        write_image(d / "overlays" / "grid_before_after.png", tile(tiles, cols=2))
    # the top-level outputs
    for f in ("metrics.json", "results_syn.csv", "results_selfsup.csv", "results_syn_calibrated.csv",
              "results_selfsup_calibrated.csv", "recall_add_s.png"):
        if (d / f).is_file():
            shutil.copyfile(d / f, out / f)
    if (d / "overlays").is_dir():
        shutil.copytree(d / "overlays", out / "overlays", dirs_exist_ok=True)
    return {"metrics": str(out / "metrics.json"), "mean_gain": metrics["gain"]["mean"]}


# ---------------------------------------------------------------- the loop
def _check_inputs(cfg: SelfSupConfig, ds: BopDataset) -> None:
    """Clear errors before any work: images without a camera/photo, objects without a model."""
    scene = ds.scene(cfg.scene_id, cfg.split)
    for name in ("train_images", "test_images"):
        missing = [im for im in getattr(cfg, name) if im not in scene.cameras]
        if missing:
            raise DataError(f"{scene.path / 'scene_camera.json'}: {name} {missing[:10]} are not images of "
                            f"scene {cfg.scene_id} ({len(scene.cameras)} images, ids {scene.image_ids[:5]}...)")
    for oid in cfg.obj_ids:
        ds.model_path(oid)
    if ds.camera is None:
        raise DataError(f"{ds.root / 'camera.json'}: needed (image size)")


def run_selfsup(cfg: SelfSupConfig) -> dict:
    """Run (or resume) the loop; returns a summary with the metrics and which stages ran."""
    cfg.validate()
    _threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_info(out, "selfsup", cfg, cfg.seed)
    ds = BopDataset(cfg.dataset)
    _check_inputs(cfg, ds)
    runner = StageRunner(out)
    base = {"dataset": str(Path(cfg.dataset).resolve()), "scene_id": cfg.scene_id, "split": cfg.split,
            "obj_ids": list(cfg.obj_ids), "seed": cfg.seed, "device": cfg.device}
    pose_net = {k: getattr(cfg, k) for k in ("input_size", "width", "patch_pnp", "batch_size", "views", "depth_mm")}

    def run(name, key, fn):
        def wrapped(d):
            write_run_info(d, name.replace("/", "_"), {"stage": name, "key": key, "config": to_jsonable(cfg)},
                           cfg.seed)
            return fn(d)
        return runner.run(name, key, wrapped), key_hash(key)

    # (1)
    cad_renders, h_cr = {}, []
    if cfg.pose_model:
        k1 = {**base, "pose_model": str(Path(cfg.pose_model).resolve()), "sha": file_hash(cfg.pose_model)}
        pre, h_pre = run("pretrain", k1, lambda d: stage_given_model(cfg, d))
    else:
        if cfg.pretrain_renders > 0:
            cr_key = {k: getattr(cfg, k) for k in ("pretrain_renders", "render_size", "render_pad", "render_samples",
                                                   "render_denoise", "recipe", "backgrounds", "render_occluders",
                                                   "views", "depth_mm")}
            for oid in cfg.obj_ids:
                cad_renders[oid], h = run(f"cad_render/obj_{oid:06d}", {**base, "obj": oid, **cr_key},
                                          lambda d, oid=oid: stage_render(cfg, cad_render_job(cfg, ds, oid, d)))
                h_cr.append(h)
        k1 = {**base, **pose_net, "synth_crops": cfg.synth_crops, "minutes": cfg.pretrain_minutes,
              "iterations": None if cfg.pretrain_minutes is not None else cfg.pretrain_iterations,
              "cad_renders": h_cr, "crops_per_instance": cfg.finetune_crops_per_instance}
        pre, h_pre = run("pretrain", k1, lambda d: stage_pretrain(cfg, ds, cad_renders, d))
    ck, h_ck = pre["checkpoint"], h_pre
    predict_key = {"train_images": sorted(cfg.train_images), "box_seed": cfg.box_seed, "pose_mode": cfg.pose_mode}
    ft_key = {"minutes": cfg.finetune_minutes,
              "iterations": None if cfg.finetune_minutes is not None else cfg.finetune_iterations,
              "crops_per_instance": cfg.finetune_crops_per_instance, "synth_crops": cfg.finetune_synth,
              "batch_size": cfg.batch_size, "views": cfg.views, "depth_mm": cfg.depth_mm}
    if cfg.finetune_cad_renders:  # only when on: runs without it keep their cached fine-tuning
        ft_key["cad_renders"] = h_cr
    loops, loop_models = [], []
    for L in range(1, cfg.loops + 1):
        p = f"loop{L}"
        if cfg.scheme == "gt":
            lab, h_lab = run(f"{p}/labels", {**base, "scheme": "gt", "train_images": sorted(cfg.train_images)},
                             lambda d: stage_gt_labels(cfg, ds, d))
        else:
            lab, h_lab = run(f"{p}/labels", {**base, "model": h_ck, **predict_key},
                             lambda d, ck=ck: stage_predict_labels(cfg, ds, ck, d))
        rec = {"loop": L, "labels": lab["source"], "n_labels": {k: v["n"] for k, v in lab["per_object"].items()}}
        if cfg.scheme == "pseudo":
            ps, h_ps = run(f"{p}/pseudo", {"labels": h_lab, "evals": cfg.pseudo_evals, "scale": cfg.pseudo_scale},
                           lambda d, lab=lab: stage_pseudo(cfg, ds, lab, d))
            rec["refine"] = ps["refine"]
            ft, h_ft = run(f"{p}/finetune", {**base, "init": h_ck, "pseudo": h_ps, **ft_key},
                           lambda d, ck=ck, ps=ps: stage_finetune_pseudo(cfg, ds, ck, ps, pre, d))
        else:
            renders, h_r = {}, []
            tex_key = {k: getattr(cfg, k) for k in ("texture_pretrain_iters", "texture_iters", "texture_crop_size",
                                                    "texture_batch_images", "texture_width", "use_adv", "use_reg",
                                                    "bake_resolution")}
            ren_key = {k: getattr(cfg, k) for k in ("renders", "render_size", "render_pad", "render_samples",
                                                    "render_denoise", "recipe", "backgrounds", "render_rot_deg",
                                                    "render_lateral_mm", "render_depth_frac", "render_occluders",
                                                    "render_emission")}
            rec["texture"] = {}
            for oid in cfg.obj_ids:
                lo = lab["per_object"][str(oid)]
                tx, h_tx = run(f"{p}/texture/obj_{oid:06d}", {**base, "obj": oid, "labels": h_lab, **tex_key},
                               lambda d, oid=oid, lo=lo: stage_texture(cfg, oid, lo, d))
                rec["texture"][str(oid)] = tx.get("psnr_train_views_db")
                rn, h_rn = run(f"{p}/render/obj_{oid:06d}", {**base, "obj": oid, "texture": h_tx, "loop": L,
                                                             "labels": h_lab, **ren_key},
                               lambda d, oid=oid, tx=tx, lo=lo: stage_render(
                                   cfg, render_job(cfg, ds, oid, tx["model"], lo["poses"], L, d)))
                renders[oid] = rn
                h_r.append(h_rn)
            chunks = _chunks(renders, cad_renders if cfg.finetune_cad_renders else {})
            ft, h_ft = run(f"{p}/finetune", {**base, "init": h_ck, "renders": h_r, **ft_key},
                           lambda d, ck=ck, chunks=chunks: stage_finetune_renders(cfg, ds, ck, chunks, pre, d))
        ck, h_ck = ft["checkpoint"], h_ft
        loops.append(rec)
        loop_models.append((ck, h_ck))
    # (6)
    from ..eval.evaluate import METRICS_VERSION

    ev_key = {**base, "test_images": sorted(cfg.test_images), "box_seed": cfg.box_seed, "pose_mode": cfg.pose_mode,
              "metrics": METRICS_VERSION,
              "depth_calibration": [sorted(cfg.train_images), cfg.depth_calibration_min_images]
              if cfg.depth_calibration else None}
    ev0, h0 = run("eval/syn", {**ev_key, "model": h_pre}, lambda d: stage_eval(cfg, ds, pre["checkpoint"], d))
    ev1, h1 = run("eval/selfsup", {**ev_key, "model": h_ck}, lambda d, ck=ck: stage_eval(cfg, ds, ck, d))
    extra = {"loops_detail": loops, "checkpoints": {"syn": pre["checkpoint"], "selfsup": ck}}
    rep_key = {"syn": h0, "selfsup": h1, "scheme": cfg.scheme, "overlay_frames": cfg.overlay_frames,
               "out": str(out.resolve())}
    loop_evs = None
    if cfg.loops > 1:  # does another loop help? each earlier loop's model on the same test images
        evs = [run(f"eval/loop{L}", {**ev_key, "model": h}, lambda d, c=c: stage_eval(cfg, ds, c, d))
               for L, (c, h) in enumerate(loop_models[:-1], 1)] + [(ev1, h1)]
        loop_evs = [ev for ev, _ in evs]
        rep_key["loops"] = [h for _, h in evs]
    rep, _ = run("report", rep_key, lambda d: stage_report(cfg, ds, ev0, ev1, extra, d, loop_evs))
    metrics = read_json(out / "metrics.json")
    return {"metrics": metrics, "ran": runner.ran, "skipped": runner.skipped,
            "timings": read_json(out / "timings.json"), "table_syn": ev0.get("table"),
            "table_selfsup": ev1.get("table")}
