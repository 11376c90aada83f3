"""The TexPose self-supervision loop (paper sections 3.2 and 4): the list of its stages.

OUT/
  detector/                  (0) the 2D detector trained on Blender scene renders of the dataset's CAD models
                                 (none given with ``detector``; with models_dir: detector-HASH/ there)
  detections/                (0) its boxes on the train and test images (detections.json, BOP format); with
                                 predict.boxes gt-jitter: none (GT boxes with a fixed jitter, benchmark only)
  cad_render/obj_KKKKKK/     (1) Blender views of the CAD model with its own colours (random views, exact labels)
  pretrain/                  (1) f_theta on them + ray-cast crops of the CAD models (or the given checkpoint);
                                 a model of more objects (pose_objects, or a given one) restricted to the run's
  pose_model/                (1) that model of pose_objects, when it is one (with models_dir: cad_render-HASH/
                                 and pose_model-HASH/ in models_dir, shared by runs that pretrain alike)
  loopK/labels/              (2) predicted poses + visible masks on the train images (in the boxes of (0));
                                 scheme 'gt': the GT poses + z-buffered GT masks (upper bound, the ONLY
                                 place ground truth feeds training)
  loopK/pseudo/              (pseudo) render-and-compare refined poses (silhouette IoU vs predicted mask)
  loopK/texture/obj_KKKKKK/  (3) texture learned from the labels and baked (textured BOP PLY, OBJ, GLB)
  loopK/render/obj_KKKKKK/   (4) with render.frames > 0: N' Blender views of the baked model, poses matched to
                                 the labels (exact labels)
  loopK/finetune/            (5) f_theta fine-tuned on ray-cast crops of the baked model, drawn as (1)'s CAD
                                 crops are (finetune.textured_crops), and (4)'s renders (pseudo: on the real
                                 crops with pseudo labels; cad: on crops of the CAD model, the control)
  eval/syn, eval/selfsup/    (6) predictions on the test images before (1) and after (5), evaluated; with
                                 eval.depth_calibration also each model's label-free depth factor, fitted on
                                 its predictions on the train images (calibration.json), and the test
                                 estimates scaled by it (metrics "calibrated", results_*_calibrated.csv)
  report/                    metrics.json, results_*.csv, recall curves and overlays, copied to OUT/
  timings.json               wall time per stage

Every stage's key (its resolved config + upstream stage hashes, :mod:`texpose.pipeline.stages`)
is hashed into its done marker (:mod:`texpose.pipeline.cache`): a current stage is skipped, a
changed one re-run, a killed run resumes.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..data.bop import BopDataset
from ..data.io import DataError, read_json
from ..runinfo import check_device, check_render_device, set_threads, write_run_info
from . import stages as S
from .cache import StageRunner
from .config import SelfSupConfig
from .report import report


def open_run(cfg: SelfSupConfig) -> S.Run:
    """Resolve the config, check the inputs before any work, and record the run."""
    cfg = cfg.resolved()
    check_device(cfg.device)  # before hours of work: a config file's devices are not on the command line
    check_render_device(cfg.render.device, "render.device")
    set_threads(cfg.threads)
    os.environ["OMP_NUM_THREADS"] = str(cfg.threads)  # Blender and OpenCV children inherit it
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_info(out, "selfsup", cfg, cfg.seed)
    ds = BopDataset(cfg.dataset)
    scene = ds.scene(cfg.scene_id, cfg.split)
    for name in ("train_images", "test_images"):
        missing = [im for im in getattr(cfg, name) if im not in scene.cameras]
        if missing:
            raise DataError(f"{scene.path / 'scene_camera.json'}: {name} {missing[:10]} are not images of "
                            f"scene {cfg.scene_id} ({len(scene.cameras)} images, ids {scene.image_ids[:5]}...)")
    for oid in sorted(set(cfg.obj_ids) | set(cfg.pose.obj_ids)):
        ds.model_path(oid)
    if ds.camera is None:
        raise DataError(f"{ds.root / 'camera.json'}: needed (image size)")
    return S.Run(cfg, ds, StageRunner(out), StageRunner(Path(cfg.models_dir)) if cfg.models_dir else None)


def run_selfsup(cfg: SelfSupConfig) -> dict:
    """Run (or resume) the loop; returns a summary with the metrics and which stages ran."""
    run = open_run(cfg)
    cfg = run.cfg
    bx = S.boxes(run, S.detector(run))                                # (0)
    cad = S.cad_renders(run)                                          # (1)
    pre = S.pretrain(run, cad)
    model, loops, models = pre, [], []
    for L in range(1, cfg.loops + 1):
        if cfg.scheme == "cad":  # the control: the same fine-tuning, the CAD colours as the texture
            rec = {"loop": L, "labels": "none (scheme cad: the CAD model's colours)"}
            model = S.finetune_on_renders(run, L, model, pre, {}, cad, S.cad_textures(run))
            loops.append(rec)
            models.append(model)
            continue
        lab = S.labels(run, L, model, bx)                               # (2)
        rec = {"loop": L, "labels": lab.result["source"],
               "n_labels": {k: v["n"] for k, v in lab.result["per_object"].items()}}
        if cfg.scheme == "pseudo":
            ps = S.pseudo(run, L, lab)
            rec["refine"] = ps.result["refine"]
            model = S.finetune_on_pseudo(run, L, model, pre, ps)      # (5')
        else:
            tex, renders = {}, {}
            for oid in cfg.obj_ids:
                tex[oid] = S.texture(run, L, oid, lab)                # (3)
                renders[oid] = S.textured_renders(run, L, oid, tex[oid], lab)  # (4)
            rec["texture"] = {str(o): t.result.get("psnr_train_views_db") for o, t in tex.items()}
            rec["texture_models"] = {str(o): t.result["model"] for o, t in tex.items()}
            model = S.finetune_on_renders(run, L, model, pre, renders, cad, tex)   # (5)
        loops.append(rec)
        models.append(model)
    ev0, ev1 = S.evaluation(run, "syn", pre, bx), S.evaluation(run, "selfsup", model, bx)     # (6)
    # does another loop help? each earlier loop's model on the same test images
    loop_evs = [S.evaluation(run, f"loop{L}", m, bx) for L, m in enumerate(models[:-1], 1)] + [ev1] \
        if cfg.loops > 1 else []
    extra = {"boxes": bx.result["source"], "loops_detail": loops, "checkpoints": {"syn": pre.result["checkpoint"],
                                                    "selfsup": model.result["checkpoint"]}}
    report(run, ev0, ev1, loop_evs, extra)
    out = Path(cfg.out)
    return {"metrics": read_json(out / "metrics.json"), "ran": run.runner.ran, "skipped": run.runner.skipped,
            "timings": read_json(out / "timings.json"), "table_syn": ev0.result.get("table"),
            "table_selfsup": ev1.result.get("table")}
