"""The embedded demo of ``texpose selfsup`` (no ``--dataset``): self-supervision where the texture is
the only gap between the renders and the photos.

On a real dataset the photos differ from the renders in many ways at once (sensor, light, clutter,
occlusion, texture). TexPose's claim is narrower: where the renders differ from the photos by the
texture, learning the texture from the estimator's own predictions closes the gap. Here the photos
are Blender renders themselves, of objects whose true texture is known, so the claim is tested alone:

1. objects (:mod:`texpose.data.demo_object`): the bake demo's blob (``objects 2``: and a bent capsule),
   each with a known true texture and a "CAD" model whose colours are blurred, washed out and cast;
2. "photos": Cycles renders of the *true-textured* objects under the bundled HDRIs, with distractor and
   occluder primitives, camera blur and sensor noise, at the estimator's distances (LM-O's camera):
   ``n_train`` unlabelled training photos and ``n_test`` test photos per object, one BOP scene
   (OUT/data; its models/ hold the CAD colours only, models_true/ the truth, which only (c) and the
   scores read);
3. (a) the estimator trained on renders of the CAD colours (the pose recipe, at the demo's budget):
   the loop's eval/syn; (b) the loop as ``texpose selfsup`` runs it on a dataset (OUT/texpose): poses and
   masks predicted on the training photos, the poses searched against the photos with the CAD colours
   (texpose.pose.search: the estimator is ~17 deg off there, the search brings them to ~6), the texture
   learned from them, baked, rendered and the estimator fine-tuned; (c) the upper bound: (a) fine-tuned
   with the same budget on renders of the *true* texture at the same poses (OUT/true_texture: (b) and (c)
   differ by the texture alone); (d) the pseudo-pose baseline (OUT/pseudo, on (b)'s searched labels);
   (a)-(d) share one pretraining (OUT/models) and the jittered GT boxes;
4. the texture against the truth: unlit renders of the learned atlas (from the predicted poses, and from
   the GT poses: OUT/gt_poses) and of the CAD colours against the true texture at the test photos' poses;
5. OUT/report.json (its ``"demo"``: ADD(-S) of (a)-(d), texture PSNR), OUT/report.html, figures.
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
from ..data.bop import BopDataset
from ..data.io import read_json, write_image, write_json
from ..pose.config import PoseTrainConfig, pose_recipe
from ..pose.search import PoseSearchConfig
from ..runinfo import config_key, key_hash, to_jsonable, write_run_info
from ..texture.config import LearnConfig, PretrainConfig, TextureConfig
from .config import FinetuneConfig, PredictConfig, RenderStageConfig, SelfSupConfig

log = logging.getLogger(__name__)

METHODS = {"a": "(a) synthetic-only (CAD colours)", "b": "(b) TexPose (texture from predicted poses)",
           "c": "(c) upper bound (true texture)", "d": "(d) pseudo-pose baseline"}
#: LM-O's camera (Hinterstoisser et al.'s Kinect, BOP's lmo camera.json): the crops the estimator expects
LMO_CAMERA = {"width": 640, "height": 480, "fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899}
#: the photos' material: glossier or duller plastic per frame; (c)'s renders use the same
PHOTO_ROUGHNESS = (0.4, 0.8)


def _demo_pose() -> PoseTrainConfig:
    """The pose recipe (texpose.pose.config.pose_recipe: clutter backgrounds, glossy crops, the amodal
    mask) at the demo's budget: 4000 iterations of 32 (about 17 min on 2 cores). Its learning curve on
    held-out ray-cast crops of the CAD colours (benchmarks/pose_heldout.py on the demo's data, 4000
    iterations): 96.2 / 16.9 / 9.0 / 6.9 deg median rotation error at 1000 / 2000 / 3000 / 4000; at 2000
    iterations (a) was 37.3 deg off on the test photos, at 4000 13.5 deg (seed 0, docs/experiments.md)."""
    return replace(pose_recipe("cpu"), iterations=4000)


def _demo_render() -> RenderStageConfig:
    """(4) 200 crops of the baked model per object, no CAD renders: pretraining uses ray-cast crops."""
    return RenderStageConfig(frames=200, cad_frames=0)


def _demo_texture() -> LearnConfig:
    return LearnConfig(pretrain=PretrainConfig(iters=400), train=TextureConfig(iters=400))


@dataclass
class SelfSupDemoConfig:
    """The demo's sizes: one object in about 50 minutes on 2 CPU cores (seed 1, from scratch: 51;
    docs/experiments.md)."""

    out: str = "runs/selfsup_demo"
    seed: int = 0
    objects: int = 1                          # 1: the blob; 2: and the bent capsule
    n_train: int = 60                         # unlabelled training photos per object
    n_test: int = 60                          # test photos per object (their GT feeds the evaluation only)
    samples: int = 16                         # Cycles samples of the photos
    # one persistent OIDN filter per worker (texpose.render.blender.oidn): Cycles' own ("cycles") sets one up
    # per frame and took 10 s per 640 x 480 photo here, which alone would spend two thirds of the budget
    denoise: str = "oidn"
    denoise_quality: str = "balanced"
    occluders: tuple[int, int] = (0, 2)       # primitives in front of the object per photo
    distractors: tuple[int, int] = (2, 5)     # object-sized primitives beside and behind it
    # Gaussian camera blur (sigma, px) per photo: at least a lens's prefilter, as the renders' colour is
    # point-sampled at the pixel centres (exact labels) and would otherwise alias where no photo does
    blur_px: tuple[float, float] = (0.5, 1.0)
    noise: tuple[float, float] = (0.0, 0.02)    # Gaussian sensor noise (sigma, of full scale) per photo
    render_device: str = "cpu"                # Cycles of every render (cuda / optix on a GPU)
    device: str = "cpu"                       # torch
    threads: int | None = None                # None: every core (the demo is one process)
    progress: bool = True
    # the loop's stages (texpose.pipeline.config), sized for the budget
    pose: PoseTrainConfig = field(default_factory=_demo_pose)
    texture: LearnConfig = field(default_factory=_demo_texture)
    bake: BakeConfig = field(default_factory=lambda: BakeConfig(resolution=512))
    render: RenderStageConfig = field(default_factory=_demo_render)
    # on the Blender renders of (4) and the pretraining's CAD crops, as measured (the loop's default is
    # ray-cast crops of the baked model alone: finetune.textured_crops)
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(iterations=600, textured_crops=0,
                                                                            synth_crops=None))
    # the labels' wide-reach search with the CAD colours (texpose.pose.search): the demo's estimator is ~17 deg
    # off on the training photos, beyond what the texture can be learned from (seed 0: 17.4 -> 7.1 deg median)
    search: PoseSearchConfig = field(default_factory=lambda: PoseSearchConfig(enabled=True))

    def __post_init__(self):
        errs = [] if self.seed >= 0 else [f"seed: must be >= 0, got {self.seed}"]
        if self.objects not in (1, 2):
            errs.append(f"objects: 1 or 2, got {self.objects}")
        if self.n_train < 1 or self.n_test < 1:
            errs.append(f"n_train and n_test: >= 1, got {self.n_train}, {self.n_test}")
        for name in ("blur_px", "noise"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                errs.append(f"{name}: need 0 <= lo <= hi, got {[lo, hi]}")
        if errs:
            raise ConfigError("invalid selfsup demo config:\n  - " + "\n  - ".join(errs))

    @property
    def obj_ids(self) -> list[int]:
        return list(range(1, self.objects + 1))


# ---------------------------------------------------------------- the photos
@dataclass
class DemoData:
    root: Path                       # the BOP dataset: models/ (CAD colours), camera.json, test/000000
    true_models: dict[int, Path]     # obj_id -> the true-textured PLY
    train: dict[int, list[int]]      # obj_id -> unlabelled training image ids
    test: dict[int, list[int]]       # obj_id -> test image ids

    @property
    def train_images(self) -> list[int]:
        return sorted(i for v in self.train.values() for i in v)

    @property
    def test_images(self) -> list[int]:
        return sorted(i for v in self.test.values() for i in v)


def photo_job(cfg: SelfSupDemoConfig, oid: int, true_model: Path, out: Path):
    """The Blender job of one object's photos: its true texture, HDRI light and background, primitives
    beside, behind and in front of it, the upper hemisphere at the estimator's distances."""
    from ..render.spec import (CameraSpec, CropSpec, JobSpec, MaterialSpec, ObjectSpec, PoseSource, RandomViews,
                               RecipeSpec, RenderSettings)

    c = LMO_CAMERA
    views = RandomViews(distance_mm=tuple(cfg.pose.depth_mm), elevation_deg=(-10.0, 89.0), inplane_deg=(-45.0, 45.0),
                        max_truncation=0.0)
    return JobSpec(objects=[ObjectSpec(str(true_model), oid, MaterialSpec(kind="vertex", roughness=PHOTO_ROUGHNESS))],
                   out_dir=str(out), num_frames=cfg.n_train + cfg.n_test,
                   seed=int(seed_sequence(cfg.seed, "selfsup_demo_photos", oid).generate_state(1)[0]), split="test",
                   pose=PoseSource(kind="random", random=views),
                   camera=CameraSpec(cam_K=[c["fx"], 0.0, c["cx"], 0.0, c["fy"], c["cy"], 0.0, 0.0, 1.0],
                                     width=c["width"], height=c["height"]),
                   crop=CropSpec(enabled=False),
                   recipe=RecipeSpec(name="hdri", params={"occluders": list(cfg.occluders),
                                                          "distractors": list(cfg.distractors)}),
                   render=RenderSettings(samples=cfg.samples, denoise=cfg.denoise, denoise_quality=cfg.denoise_quality,
                                         device=cfg.render_device, coords=False))


def camera_effects(rgb: np.ndarray, rng: np.random.Generator, blur_px: tuple[float, float],
                   noise: tuple[float, float]) -> np.ndarray:
    """A photo's camera: Gaussian blur of sigma U(blur_px) (defocus, motion) and Gaussian sensor noise of
    sigma U(noise) x 255. rgb (H, W, 3) uint8 -> uint8."""
    import cv2

    img = rgb.astype(np.float32)
    s = rng.uniform(*blur_px)
    if s > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), s)
    img = img + rng.normal(0.0, rng.uniform(*noise) * 255.0, img.shape).astype(np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def make_demo_data(cfg: SelfSupDemoConfig, out: Path) -> DemoData:
    """OUT/data: the demo objects and their photos as one BOP scene (test/000000); object k's frames
    are ids k0 .. k0 + n_train + n_test - 1, the first n_train of them for training. Cached: a
    finished data folder (its .done marker holds the config's key) is reused."""
    from ..data.demo_object import write_demo_objects
    from ..data.io import atomic_path, read_mask, read_rgb
    from ..render.runner import run_job

    names = ("seed", "objects", "n_train", "n_test", "samples", "denoise", "denoise_quality", "occluders",
             "distractors", "blur_px", "noise")
    key = key_hash({k: to_jsonable(getattr(cfg, k)) for k in names} | {"depth_mm": list(cfg.pose.depth_mm)})
    root, per = out / "data", cfg.n_train + cfg.n_test
    ids = {oid: list(range(k * per, (k + 1) * per)) for k, oid in enumerate(cfg.obj_ids)}
    data = DemoData(root, {o: root / "models_true" / f"obj_{o:06d}.ply" for o in cfg.obj_ids},
                    {o: v[:cfg.n_train] for o, v in ids.items()}, {o: v[cfg.n_train:] for o, v in ids.items()})
    done = root / ".done"
    if done.is_file() and done.read_text().strip() == key:
        return data
    started = out / "photo_renders" / ".key"
    if not (started.is_file() and started.read_text().strip() == key):  # another config's photos: start over
        for d in (root, out / "photo_renders"):
            if d.exists():
                shutil.rmtree(d)
        started.parent.mkdir(parents=True)
        started.write_text(key)
    elif root.exists():  # a killed run: its finished frames are kept in photo_renders, the scene made again
        shutil.rmtree(root)
    objs = write_demo_objects(out / "objects", cfg.obj_ids, seed=cfg.seed)
    (root / "models").mkdir(parents=True)
    (root / "models_true").mkdir()
    for oid, o in objs.items():  # the dataset holds the CAD colours, as a user's would
        shutil.copy2(o.cad_path, root / "models" / o.cad_path.name)
        shutil.copy2(o.gt_path, data.true_models[oid])
    shutil.copy2(out / "objects" / "models" / "models_info.json", root / "models" / "models_info.json")
    c = LMO_CAMERA
    write_json(root / "camera.json", {**c, "depth_scale": 0.1})
    sd = root / "test" / "000000"
    gts, cams, infos = {}, {}, {}
    for oid in cfg.obj_ids:
        job = photo_job(cfg, oid, data.true_models[oid], out / "photo_renders" / f"obj_{oid:06d}")
        src = Path(run_job(job, workers=1, threads=cfg.threads, progress=cfg.progress)) / "test" / "000000"
        rng = np.random.default_rng(seed_sequence(cfg.seed, "selfsup_demo_camera", oid))
        g, cm, inf = (read_json(src / f) for f in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"))
        for j, im in enumerate(ids[oid]):
            s = str(j)
            gts[str(im)], cams[str(im)], infos[str(im)] = g[s], cm[s], inf[s]
            write_image(sd / "rgb" / f"{im:06d}.png",
                        camera_effects(read_rgb(src / "rgb" / f"{j:06d}.png"), rng, cfg.blur_px, cfg.noise))
            for sub, suffix in (("depth", ""), ("mask", "_000000"), ("mask_visib", "_000000")):
                name = f"{j:06d}{suffix}.png"
                if (src / sub / name).is_file():
                    (sd / sub).mkdir(parents=True, exist_ok=True)
                    shutil.copy2(src / sub / name, sd / sub / f"{im:06d}{suffix}.png")
            if not read_mask(sd / "mask_visib" / f"{im:06d}_000000.png").any():
                log.warning("demo photo %d: object %d entirely hidden by an occluder", im, oid)
    for name, d in (("scene_gt.json", gts), ("scene_camera.json", cams), ("scene_gt_info.json", infos)):
        write_json(sd / name, d)
    with atomic_path(done) as tmp:
        tmp.write_text(key)
    return data


# ---------------------------------------------------------------- the runs
def loop_config(cfg: SelfSupDemoConfig, data: DemoData, scheme: str, out: Path) -> SelfSupConfig:
    """The loop's config on the demo's photos: jittered GT boxes (named so in the report), one shared
    pretraining in OUT/models."""
    return SelfSupConfig(dataset=str(data.root), scene_id=0, split="test", obj_ids=cfg.obj_ids,
                         train_images=data.train_images, test_images=data.test_images, out=str(out), scheme=scheme,
                         models_dir=str(Path(cfg.out) / "models"), device=cfg.device, threads=cfg.threads or 1,
                         seed=cfg.seed, progress=cfg.progress, pose=cfg.pose,
                         predict=PredictConfig(boxes="gt-jitter", search=cfg.search), texture=cfg.texture,
                         bake=cfg.bake, render=replace(cfg.render, device=cfg.render_device), finetune=cfg.finetune)


def share_labels(src: Path, dst: Path) -> None:
    """(d)'s labels are (b)'s: the same model, boxes, photos and search, so the same stage key. Copy (b)'s
    finished stage (its recorded paths moved along) instead of predicting and searching again; the cache
    still checks the key when (d) runs, and re-runs the stage should it differ."""
    from .cache import DONE

    s, d = src / "loop1" / "labels", dst / "loop1" / "labels"
    if not (s / DONE).is_file() or (d / DONE).is_file():
        return
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(s, d)
    for f in {d / DONE, *d.glob("**/*.json")}:
        f.write_text(f.read_text().replace(str(s.resolve()), str(d.resolve())).replace(str(s), str(d)))


def upper_bound(lc: SelfSupConfig, data: DemoData, out: Path) -> dict:
    """(c): the pretrained model of (b) fine-tuned as (b) is, on renders of the *true* texture at the poses
    (b) rendered its baked texture at; returns its evaluation's result. (b)'s stages are read from its
    cache (their keys are current), the new ones run in ``out``."""
    from ..render.spec import MaterialSpec, ObjectSpec
    from . import stages as S
    from .cache import file_hash
    from .loop import open_run

    run_b, run_c = open_run(lc), open_run(replace(lc, out=str(out)))
    bx = S.boxes(run_b, None)
    cad = S.cad_renders(run_b)
    pre = S.pretrain(run_b, cad)
    lab = S.labels(run_b, 1, pre, bx)
    renders = {}
    for oid in lc.obj_ids:
        poses = S.matched_poses(run_b.cfg, oid, S.texture(run_b, 1, oid, lab), lab)
        name, true = f"loop1/render/obj_{oid:06d}", str(data.true_models[oid])
        job = replace(S.render_job(run_c.cfg, run_c.ds, oid, true, poses, 1, run_c.dir(name)),
                      objects=[ObjectSpec(true, oid, MaterialSpec(kind="vertex", roughness=PHOTO_ROUGHNESS))])
        key = {**run_c.base, "job": config_key(job), "true_texture": file_hash(true), "labels": lab.hash}
        renders[oid] = run_c.stage(name, key, lambda d, job=job: S.render(run_c.cfg, job))
    ft = S.finetune_on_renders(run_c, 1, pre, pre, renders, cad)
    return S.evaluation(run_c, "selfsup", ft, bx).result


def gt_pose_textures(lc: SelfSupConfig, out: Path) -> dict[int, str]:
    """The texture learned and baked as in (b), from the GT poses and masks of the training photos
    (the loop's scheme gt, stage (3) only): obj_id -> baked PLY."""
    from . import stages as S
    from .loop import open_run

    run = open_run(replace(lc, scheme="gt", out=str(out)))
    lab = S.labels(run, 1, None, None)
    return {oid: S.texture(run, 1, oid, lab).result["model"] for oid in lc.obj_ids}


# ---------------------------------------------------------------- the scores
def texture_scores(data: DemoData, learned: dict[str, dict[int, str]], out: Path, n_figure: int = 3) -> dict:
    """Masked PSNR (dB) against the true texture of unlit renders of the CAD colours and of each learned
    atlas at the test photos' GT poses (inside the true silhouette; ``*_wb`` after the per-channel gain
    that fits the truth best: albedo against radiance under unknown light), per object and the mean over
    objects; writes texture_vs_truth.png (photo | CAD | learned ... | truth, zoomed test crops)."""
    from ..eval.image_metrics import masked_psnr, white_balanced
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from ..texture.renders import image_grid
    from .report import zoom_on

    ds = BopDataset(data.root)
    scene = ds.scene(0, "test")
    per_obj, rows = {}, []
    for oid, ims in data.test.items():
        casters = {"true": MeshRaycaster(load_mesh(data.true_models[oid])),
                   "cad": MeshRaycaster(load_mesh(ds.model_path(oid))),
                   **{k: MeshRaycaster(load_mesh(v[oid])) for k, v in learned.items()}}
        scores = {k: [] for k in casters if k != "true"}
        wb = {k: [] for k in scores}
        for n, im in enumerate(ims):
            g = next(x for x in scene.gt[im] if x.obj_id == oid)
            K = scene.camera(im).cam_K
            H, W = scene.rgb(im).shape[:2]
            ren = {k: c.render(g.T_m2c, K, H, W, with_color=True) for k, c in casters.items()}
            m = ren["true"].hit
            for k in scores:
                mk = m & ren[k].hit
                scores[k].append(masked_psnr(ren[k].color, ren["true"].color, mk))
                wb[k].append(masked_psnr(white_balanced(ren[k].color, ren["true"].color, mk), ren["true"].color, mk))
            if n < n_figure:
                zoom = zoom_on([g], {oid: casters["true"]}, K, 160)
                rows.append([zoom.warp(scene.rgb(im))] + [zoom.warp(ren[k].color) for k in scores]
                            + [zoom.warp(ren["true"].color)])
        per_obj[str(oid)] = {k: float(np.mean(v)) for k, v in scores.items()} | \
            {f"{k}_wb": float(np.mean(v)) for k, v in wb.items()}
    write_image(out / "texture_vs_truth.png", image_grid(rows))
    keys = list(next(iter(per_obj.values())))
    return {"per_object": per_obj, "mean": {k: float(np.mean([v[k] for v in per_obj.values()])) for k in keys},
            "columns": ["photo", "cad", *learned, "true"]}


def label_pose_errors(data: DemoData, labels: Path) -> dict:
    """Median rotation (deg) and translation (mm) errors against the truth of (b)'s labels on the training
    photos, as predicted and after the search (where it ran): {oid: {"predicted": .., "searched": ..}}."""
    from ..data.results import read_results
    from ..eval.pose_metrics import re_te

    scene = BopDataset(data.root).scene(0, "test")
    before = labels / "before_search"
    folders = [("predicted", before), ("searched", labels)] if before.is_dir() else [("predicted", labels)]
    out = {}
    for oid in data.train:
        row = {}
        for k, d in folders:
            ests = read_results(d / f"obj_{oid:06d}" / "poses.csv")
            gts = [next(x for x in scene.gt[e.im_id] if x.obj_id == oid).T_m2c for e in ests]
            re, te = re_te(np.stack([e.T_m2c for e in ests]), np.stack(gts)) if ests else (np.zeros(0),) * 2
            row[k] = {"median_re_deg": float(np.median(re)), "median_te_mm": float(np.median(te)),
                      "re_below_10deg": float((re < 10).mean()), "views": len(re)}
        out[str(oid)] = row
    return out


METRIC_KEYS = ("add_s_recall", "proj2d_recall", "cm5deg5_recall", "median_re_deg", "median_depth_error")


def method_table(evals: dict[str, dict]) -> dict:
    """{method: {"per_object": {oid: {metric: value}}, "mean": {...}}} of the evaluations' metrics (recall
    in %, rotation error in degrees, depth error in %)."""
    scale = {"add_s_recall": 100, "proj2d_recall": 100, "cm5deg5_recall": 100, "median_re_deg": 1,
             "median_depth_error": 100}

    def row(m: dict) -> dict:
        return {k: (None if m.get(k) is None else float(m[k]) * scale[k]) for k in METRIC_KEYS}
    return {k: {"per_object": {o: row(v) for o, v in ev["metrics"]["per_object"].items()},
                "mean": row(ev["metrics"]["mean"])} for k, ev in evals.items()}


def recall_figure(evals: dict[str, dict], path: Path) -> None:
    from ..eval.plots import plot_recall_curves

    curves = {f"obj {o} {METHODS[k]}": (np.asarray(th), np.asarray(r))
              for k, ev in evals.items() for o, (th, r) in ev["curves"].items()}
    plot_recall_curves(curves, path)


def _result(stage_dir: Path) -> dict:
    """The recorded result of a finished loop stage."""
    from .cache import DONE

    return read_json(stage_dir / DONE)["result"]


def demo_report(cfg: SelfSupDemoConfig, data: DemoData, table: dict, tex: dict, secs: dict,
                label_errors: dict | None = None) -> dict:
    """report.json: the demo's headline numbers, the per-object metrics of (a)-(d), the texture scores."""
    out = Path(cfg.out)
    add_s = {k: table[k]["mean"]["add_s_recall"] for k in METHODS}
    gap = add_s["c"] - add_s["a"]
    return {
        "demo": {"add_s": add_s,
                 "texture_psnr_vs_true": {k: tex["mean"][k] for k in ("cad", "learned_predicted_poses",
                                                                     "learned_gt_poses")}},
        "what": "ADD(-S) recall (%) on the test photos of (a)-(d) (mean over objects; per_object beside it); "
                "texture_psnr_vs_true: masked PSNR (dB) of unlit renders against the true texture at the test "
                "photos' poses (the CAD colours, the texture learned from the predicted poses, from the GT poses)",
        "gap_closed": None if gap <= 0 else (add_s["b"] - add_s["a"]) / gap,
        "methods": METHODS, "metrics": table, "texture": tex,
        "label_pose_errors": label_errors,
        "label_pose_errors_what": "(b)'s labels on the training photos against their truth (read for this report "
                                  "only): as the estimator predicted them and after the search (predict.search)",
        "boxes": "jittered ground-truth boxes (predict.boxes gt-jitter, the same for every method): the demo "
                 "measures poses, not detection",
        "photos": {"train_per_object": cfg.n_train, "test_per_object": cfg.n_test, "dataset": str(data.root),
                   "train_images": {str(o): v for o, v in data.train.items()},
                   "test_images": {str(o): v for o, v in data.test.items()}},
        "runs": {"a, b": str(out / "texpose"), "c": str(out / "true_texture"), "d": str(out / "pseudo"),
                 "texture from GT poses": str(out / "gt_poses"), "shared pretraining": str(out / "models")},
        "seconds": secs, "config": to_jsonable(cfg),
    }


def run_selfsup_demo(cfg: SelfSupDemoConfig) -> dict:
    """Run (or resume: every stage is cached) the demo end to end; returns the report (also written to
    OUT/report.json and OUT/report.html)."""
    from ..runinfo import set_threads
    from .loop import run_selfsup

    t0 = time.perf_counter()
    out = Path(cfg.out)
    validate_stages(cfg)
    out.mkdir(parents=True, exist_ok=True)
    cfg = replace(cfg, threads=set_threads(cfg.threads))
    write_run_info(out, "selfsup_demo", cfg, cfg.seed)
    # wall time of the call that did each part's work: a resumed call keeps the earlier times of the parts
    # it found cached (as the loop's timings.json does)
    before = read_json(out / "report.json").get("seconds", {}) if (out / "report.json").is_file() else {}
    secs = {}

    def timed(name, fn, *a):
        t = time.perf_counter()
        r = fn(*a)
        dt = round(time.perf_counter() - t, 1)
        secs[name] = before[name] if dt < 2.0 and name in before else dt
        return r

    data = timed("photos", make_demo_data, cfg, out)
    lc = loop_config(cfg, data, "texpose", out / "texpose")
    timed("b_texpose", run_selfsup, lc)
    share_labels(out / "texpose", out / "pseudo")
    timed("d_pseudo", run_selfsup, replace(lc, scheme="pseudo", out=str(out / "pseudo")))
    ev_c = timed("c_true_texture", upper_bound, lc, data, out / "true_texture")
    gt_tex = timed("texture_from_gt_poses", gt_pose_textures, lc, out / "gt_poses")
    evals = {"a": _result(out / "texpose" / "eval" / "syn"), "b": _result(out / "texpose" / "eval" / "selfsup"),
             "c": ev_c, "d": _result(out / "pseudo" / "eval" / "selfsup")}
    learned = {"learned_predicted_poses": {o: str(out / "texpose" / "loop1" / "texture" / f"obj_{o:06d}" /
                                                  f"obj_{o:06d}.ply") for o in cfg.obj_ids},
               "learned_gt_poses": gt_tex}
    tex = timed("texture_scores", texture_scores, data, learned, out)
    recall_figure(evals, out / "recall_add_s.png")
    secs["total"] = round(sum(v for k, v in secs.items() if k != "total"), 1)
    secs["this_call"] = round(time.perf_counter() - t0, 1)
    report = demo_report(cfg, data, method_table(evals), tex, secs,
                         label_pose_errors(data, out / "texpose" / "loop1" / "labels"))
    write_json(out / "report.json", report)
    from .pages import selfsup_demo_page

    selfsup_demo_page(out, report)
    return report


def validate_stages(cfg: SelfSupDemoConfig) -> None:
    """Fail before any render when a stage config is invalid (the loop's own validation)."""
    lc = SelfSupConfig(dataset=".", scene_id=0, obj_ids=cfg.obj_ids, train_images=[0], test_images=[1], out=".",
                       pose=cfg.pose, texture=cfg.texture, bake=cfg.bake, render=cfg.render, finetune=cfg.finetune,
                       predict=PredictConfig(boxes="gt-jitter"))
    try:
        lc.resolved()
    except ConfigError as e:
        raise ConfigError(str(e).replace("config: invalid self-supervision config", "selfsup demo: invalid config")) \
            from None


__all__ = ["SelfSupDemoConfig", "run_selfsup_demo", "make_demo_data"]
