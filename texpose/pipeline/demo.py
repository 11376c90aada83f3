"""The embedded demo of ``texpose bake`` / ``python scripts/bake_texture.py`` (no arguments).

Offline and self-contained:
1. make the demo object (:mod:`texpose.data.demo_object`): a mesh with a known true texture,
   and its CAD model carrying poor, washed-out colours;
2. render "real" photos of the *true* object with Blender (Cycles, HDRI light and
   background, random views);
3. perturb their poses like a pose estimator would (5 deg, 5 mm lateral, 2 % depth);
4. learn the texture from the photos at the noisy poses and the photos' visible masks, refining
   each view's pose as it goes (views that move too far are dropped, views whose refined silhouette
   fits their mask worse keep their initial pose), bake and export it
   (:func:`texpose.pipeline.learn_bake.run_learn_bake`);
5. score it on held-out photos at their true poses: the baked atlas against the true
   texture and against the photos, next to the CAD colours; the training poses against their
   truth before and after refinement; write a side-by-side PNG (ground truth | CAD | learned)
   and report.json.
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..bake.bake import BakeConfig
from ..config import ConfigError, seed_sequence
from ..data.bop import BopDataset, GTPose, write_scene_gt
from ..data.demo_object import OBJ_ID, write_demo_object
from ..data.io import write_image, write_json
from ..geometry.mesh import load_mesh
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import perturb_pose
from ..runinfo import to_jsonable, write_run_info
from ..texture.config import LearnConfig, PretrainConfig, RefineConfig, TextureConfig
from .learn_bake import BakeInputs, LearnBakeConfig, render_textured, run_learn_bake
from .pages import demo_page

log = logging.getLogger(__name__)
DEMO_MASKS = ("photo", "pose")


def _demo_learn_bake() -> LearnBakeConfig:
    """The demo's sizes (under 10 minutes on 2 CPU cores): 600 + 500 steps, a 512^2 atlas, and the
    per-view pose refinement on: at 5 deg / 5 mm / 2 % noise the texture learned at the noisy poses
    alone smears the object's dots and bands (docs/experiments.md, 2026-12-21: CAD 14.9 -> 12.9 dB
    white-balanced without refinement, 19.4 dB with it)."""
    return LearnBakeConfig(texture=LearnConfig(pretrain=PretrainConfig(iters=600),
                                               train=TextureConfig(iters=500, refine=RefineConfig(enabled=True))),
                           bake=BakeConfig(resolution=512))


@dataclass
class DemoConfig:
    """Sizes chosen so the whole demo runs in under 10 minutes on 2 CPU cores."""

    def __post_init__(self):
        if self.masks not in DEMO_MASKS:
            raise ConfigError(f"demo masks must be one of {DEMO_MASKS}, got {self.masks!r}")

    out: str = "runs/bake_demo"
    seed: int = 0
    n_train: int = 24
    n_test: int = 6
    image_size: int = 256
    focal_px: float = 560.0
    distance_mm: tuple[float, float] = (300.0, 420.0)
    samples: int = 32
    # Cycles' own denoiser (what the demo's figures were measured with): Monte-Carlo speckle in the "photos"
    # would otherwise be learned as texture
    denoise: str = "cycles"
    rot_deg: float = 5.0
    lateral_mm: float = 5.0
    depth_frac: float = 0.02
    render_device: str = "cpu"
    # the training masks: "photo", the photos' visible masks as Blender wrote them (exact: what an accurate
    # segmenter gives; they stay with the photo, so the refinement's silhouette term and guard anchor each
    # view to it); "pose", the CAD silhouettes at the noisy poses (they move with the refined poses).
    # Seed 0 (docs/experiments.md, 2026-12-23): photo 3.17 deg / 8.43 mm -> 1.22 deg / 2.66 mm on all 24 views,
    # white-balanced 18.97 dB; pose -> 2.12 deg / 5.07 mm on 20 kept views, 17.05 dB
    masks: str = "photo"
    learn: LearnBakeConfig = field(default_factory=_demo_learn_bake)  # its seed is this config's seed


def render_photos(cfg: DemoConfig, gt_model: Path, out: Path) -> Path:
    """Blender renders of the true-texture object under the bundled HDRIs (BOP dataset)."""
    from ..render.runner import run_job
    from ..render.spec import (CameraSpec, JobSpec, MaterialSpec, ObjectSpec, PoseSource, RandomViews, RecipeSpec,
                               RenderSettings)

    S, f = cfg.image_size, cfg.focal_px
    job = JobSpec(objects=[ObjectSpec(str(gt_model), OBJ_ID, MaterialSpec(kind="vertex", roughness=(0.4, 0.8)))],
                  out_dir=str(out), num_frames=cfg.n_train + cfg.n_test, seed=cfg.seed, split="test",
                  pose=PoseSource(kind="random", random=RandomViews(distance_mm=cfg.distance_mm,
                                                                    elevation_deg=(-20.0, 85.0),
                                                                    inplane_deg=(-45.0, 45.0))),
                  camera=CameraSpec(cam_K=[f, 0.0, (S - 1) / 2.0, 0.0, f, (S - 1) / 2.0, 0.0, 0.0, 1.0],
                                    width=S, height=S),
                  recipe=RecipeSpec(name="hdri"),
                  render=RenderSettings(samples=cfg.samples, denoise=cfg.denoise, device=cfg.render_device, coords=False))
    run_job(job)
    return out


def make_photos(cfg: DemoConfig, out: Path):
    """The demo object, its photos (a BOP dataset that holds only the CAD model, as a user's
    would) and the noisy initial poses of the train photos: (object, dataset, scene, train, test)."""
    obj = write_demo_object(out / "object", seed=cfg.seed)
    photos = render_photos(cfg, obj.gt_path, out / "photos")
    (photos / "models").mkdir(exist_ok=True)
    for p in obj.models_dir.iterdir():  # the CAD model, never the true texture
        shutil.copy2(p, photos / "models" / p.name)
    bop = BopDataset(photos)
    scene = bop.scene(bop.scene_ids("test")[0], "test")
    ims = scene.image_ids
    train, test = ims[:cfg.n_train], ims[cfg.n_train:]
    # a pose estimator's error (the learner only sees these poses), from its own named stream of the seed
    rng = np.random.default_rng(seed_sequence(cfg.seed, "demo_pose_noise"))
    noisy = {im: [GTPose(g.obj_id, perturb_pose(g.T_m2c, rng, cfg.rot_deg, cfg.lateral_mm, cfg.depth_frac))
                  for g in scene.gt[im]] for im in train}
    write_scene_gt(out / "initial_poses.json", noisy)
    return obj, photos, scene, train, test


def score_held_out(obj, scene, test: list[int], baked_path: Path, out: Path) -> dict[str, list[float]]:
    """Masked PSNR of the unlit CAD colours and of the baked atlas at the held-out photos' true
    poses, against the true texture (also after a white balance) and against the photos;
    writes side_by_side.png (photo | ground truth | CAD | learned)."""
    from ..eval.image_metrics import masked_psnr, white_balanced
    from ..texture.renders import image_grid

    casters = {k: MeshRaycaster(load_mesh(p)) for k, p in (("gt", obj.gt_path), ("cad", obj.cad_path),
                                                           ("baked", baked_path))}
    scores = {k: [] for k in ("cad_vs_true_texture", "baked_vs_true_texture", "cad_vs_photo", "baked_vs_photo",
                              "cad_vs_true_texture_wb", "baked_vs_true_texture_wb")}
    rows = []
    for im in test:
        T, K = scene.gt[im][0].T_m2c, scene.camera(im).cam_K
        photo = scene.rgb(im).astype(np.float32) / 255.0
        H, W = photo.shape[:2]
        r = {k: render_textured(None, T, K, H, W, c) for k, c in casters.items()}
        m = r["gt"][1] & r["baked"][1]
        for k in ("cad", "baked"):
            scores[f"{k}_vs_true_texture"].append(masked_psnr(r[k][0], r["gt"][0], m))
            scores[f"{k}_vs_photo"].append(masked_psnr(r[k][0], photo, m))
            # up to the light's tint: albedo vs radiance under unknown light
            scores[f"{k}_vs_true_texture_wb"].append(masked_psnr(white_balanced(r[k][0], r["gt"][0], m),
                                                                 r["gt"][0], m))
        if len(rows) < 3:
            rows.append([photo, r["gt"][0], r["cad"][0], r["baked"][0]])
    write_image(out / "side_by_side.png", image_grid(rows))
    return scores


def pose_errors(scene, train: list[int], initial: Path, refined: Path | None, dropped: list[int],
                kept_initial: list[int] = ()) -> dict:
    """The training poses against their truth: median rotation (deg) and translation (mm) error of the
    initial (noisy) poses and, with refinement, of the refined ones over the views kept and over all
    (``kept_initial``: the views the guard gave back their initial pose)."""
    from ..data.bop import read_scene_gt
    from ..eval.pose_metrics import re_te

    def errors(path: Path, ims: list[int]) -> dict:
        poses = read_scene_gt(path)
        re, te = zip(*(tuple(float(x[0]) for x in re_te(poses[im][0].T_m2c, scene.gt[im][0].T_m2c)) for im in ims))
        return {"median_rot_deg": float(np.median(re)), "median_trans_mm": float(np.median(te)),
                "per_view": {str(im): [round(a, 3), round(b, 3)] for im, a, b in zip(ims, re, te)}}

    kept = [im for im in train if im not in set(dropped)]
    res = {"what": "training poses against the true ones: median rotation (deg) / translation (mm) error; "
                   "per_view: [deg, mm]", "initial": errors(initial, train), "dropped_im_ids": list(dropped),
           "kept_initial_im_ids": list(kept_initial)}
    if refined is not None and refined.is_file():
        res["initial_kept"] = errors(initial, kept) if kept else None
        res["refined_kept"] = errors(refined, kept) if kept else None
        res["refined"] = errors(refined, train)
    return res


def bake_inputs(cfg: DemoConfig, photos: Path, scene, train: list[int], out: Path) -> BakeInputs:
    """What the demo learns from: the train photos at their noisy poses, with cfg.masks' masks."""
    masks = scene.path / "mask_visib" if cfg.masks == "photo" else None
    return BakeInputs(dataset=str(photos), scene_id=scene.scene_id, obj_id=OBJ_ID, out=str(out / "baked"),
                      poses=str(out / "initial_poses.json"), images=train, masks=str(masks) if masks else None)


def run_demo(cfg: DemoConfig) -> dict:
    """Run the demo end to end; returns the report (also written to OUT/report.json)."""
    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_info(out, "demo", cfg, cfg.seed)
    obj, photos, scene, train, test = make_photos(cfg, out)
    t_render = time.perf_counter() - t0
    inp = bake_inputs(cfg, photos, scene, train, out)
    res = run_learn_bake(inp, replace(cfg.learn, seed=cfg.seed))
    t_score = time.perf_counter()
    scores = score_held_out(obj, scene, test, out / "baked" / f"obj_{OBJ_ID:06d}.obj", out)
    ref = res.report.get("pose_refinement") or {}
    poses = pose_errors(scene, train, out / "initial_poses.json",
                        Path(ref["poses"]) if ref.get("enabled") else None, ref.get("dropped_im_ids", []),
                        ref.get("kept_initial_im_ids", []))
    report = {
        "what": "PSNR (dB) inside the object on held-out photos at their true poses: unlit renders of the "
                "baked atlas and of the CAD colours against the true texture and against the photos; *_wb: after "
                "the per-channel gain that best fits the true texture (white balance)",
        "psnr_db": {k: float(np.mean(v)) for k, v in scores.items()},
        "psnr_db_per_view": {k: [float(x) for x in v] for k, v in scores.items()},
        "side_by_side": "side_by_side.png: photo | ground truth | CAD | learned (baked), held-out views",
        "n_train": len(train), "n_test": len(test),
        "pose_noise": {"rot_deg": cfg.rot_deg, "lateral_mm": cfg.lateral_mm, "depth_frac": cfg.depth_frac},
        "masks": ("the photos' visible masks (Blender's mask_visib, exact: what an accurate segmenter gives)"
                  if cfg.masks == "photo" else "CAD silhouettes at the noisy poses"),
        "pose_refinement": bool(ref.get("enabled")), "pose_errors": poses,
        "seconds": {"render_photos": t_render, **res.report["seconds"],
                    "learn_and_bake": res.report["total_seconds"], "score": time.perf_counter() - t_score,
                    "total": time.perf_counter() - t0},
        "baked_files": res.report["files"], "learn_bake_report": str(out / "baked" / "report.json"),
        "config": to_jsonable(cfg),
    }
    write_json(out / "report.json", report)
    demo_page(out, report)
    return report
