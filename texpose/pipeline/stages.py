"""The stages of the self-supervision loop (paper sections 3.2 and 4), each cached in OUT/<stage>/.

Every function takes the :class:`Run` and the :class:`Done` records of the stages it reads,
and returns its own :class:`Done`. A stage's key is its resolved stage config
(:func:`~texpose.pipeline.cache.config_key`: the sub-config, or the job / training config built
from it) plus the hashes of the stages it reads, so a change re-runs exactly what depends on it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import derive_seed
from ..data.bop import BopDataset, GTPose, read_scene_gt, write_scene_gt
from ..data.io import DataError, read_mask, write_image
from ..data.results import PoseEstimate, read_results, write_results
from ..runinfo import config_key, key_hash, to_jsonable, write_run_info
from .cache import StageRunner, file_hash
from .config import SelfSupConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Done:
    """A finished (or skipped) stage: its recorded result and the hash of its key."""

    result: Any
    hash: str


@dataclass
class Run:
    """What every stage of one run shares: the resolved config, the dataset and the cache."""

    cfg: SelfSupConfig
    ds: BopDataset
    runner: StageRunner
    models: StageRunner | None = None   # the shared models_dir of the pretraining stages, if any

    @property
    def base(self) -> dict:
        """The run-wide part of every stage's key."""
        c = self.cfg
        return {"dataset": str(Path(c.dataset).resolve()), "scene_id": c.scene_id, "split": c.split,
                "obj_ids": list(c.obj_ids), "seed": c.seed, "device": c.device}

    @property
    def model_base(self) -> dict:
        """The part of the pretraining stages' keys: no real image is read, so no scene or split,
        and their objects are in their own configs."""
        c = self.cfg
        return {"dataset": str(Path(c.dataset).resolve()), "seed": c.seed, "device": c.device}

    def stage(self, name: str, key: dict, fn: Callable[[Path], Any]) -> Done:
        """Run ``fn(stage_dir)`` unless current; its run_info records the key and the resolved tree."""
        return Done(self.runner.run(name, key, self._recorded(name, key, fn)), key_hash(key))

    def model_stage(self, name: str, key: dict, fn: Callable[[Path], Any]) -> Done:
        """A pretraining stage: in OUT/name, or, with ``models_dir``, in models_dir/name-HASH (so runs
        that pretrain alike share it and others do not overwrite it)."""
        if self.models is None:
            return self.stage(name, key, fn)
        h = key_hash(key)
        return Done(self.models.run(f"{name}-{h}", key, self._recorded(name, key, fn)), h)

    def model_dir(self, name: str, key: dict) -> Path:
        return self.dir(name) if self.models is None else self.models.stage_dir(f"{name}-{key_hash(key)}")

    def _recorded(self, name: str, key: dict, fn: Callable[[Path], Any]) -> Callable[[Path], Any]:
        def wrapped(d: Path):
            write_run_info(d, name.replace("/", "_"), {"stage": name, "key": key, "config": to_jsonable(self.cfg)},
                           self.cfg.seed)
            return fn(d)
        return wrapped

    def dir(self, name: str) -> Path:
        return self.runner.stage_dir(name)


# ---------------------------------------------------------------- (0) boxes
def detector(run: Run) -> Done | None:
    """(0) The 2D detector: the given checkpoint, or one trained on scene renders of the dataset's CAD
    models (``detect.*``; no real image read, so keyed and shared like the pretraining); None with
    ``predict.boxes`` gt-jitter."""
    cfg = run.cfg
    if cfg.predict.boxes != "detector":
        return None
    if cfg.detector:
        path = str(Path(cfg.detector).resolve())
        return Done({"checkpoint": path, "given": True}, key_hash({"detector": path, "sha": file_hash(path)}))
    from ..pose.detector.run import train_detector

    key = {**run.model_base, "detect": config_key(cfg.detect)}
    return run.model_stage("detector", key, lambda d: {
        "checkpoint": str(train_detector(cfg.detect, run.ds.root, d, progress=cfg.progress))})


def boxes(run: Run, det: Done | None) -> Done:
    """(0) The boxes that every later stage crops the real images with: the detector's on the train
    and test images (OUT/detections/detections.json), or, with gt-jitter, none here (the GT boxes
    with a fixed jitter are drawn where they are used; a benchmark-only label)."""
    cfg = run.cfg
    if det is None:
        return Done({"source": "gt-jitter (ground-truth boxes, benchmark only)", "detections": None},
                    key_hash({"boxes": "gt-jitter", "box_seed": cfg.predict.box_seed}))
    key = {**run.base, "detector": det.hash, "detect": config_key(cfg.predict.detect),
           "images": sorted(set(cfg.train_images) | set(cfg.test_images))}
    return run.stage("detections", key, lambda d: detect_images(cfg, run.ds, det.result["checkpoint"], d))


def detect_images(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, d: Path) -> dict:
    from ..data.detections import write_detections
    from ..pose.detector.infer import Detector, detect_dataset

    ims = sorted(set(cfg.train_images) | set(cfg.test_images))
    dets = detect_dataset(Detector(checkpoint, cfg.device, cfg.predict.detect), ds, [cfg.scene_id], cfg.split, ims,
                          list(cfg.obj_ids), progress=cfg.progress)
    path = write_detections(d / "detections.json", dets)
    return {"source": f"detector {checkpoint}", "detections": str(path), "n": len(dets)}


# ---------------------------------------------------------------- (1) pretraining
def cad_render_job(cfg: SelfSupConfig, ds: BopDataset, oid: int, d: Path):
    """Blender views of the CAD model with its own colours for pretraining (the paper's synthetic
    data): random views over the upper hemisphere at the LM-O distances; camera, crops, recipe and
    render settings as the loop's own renders (:func:`render_job`). Seeds: one named stream per
    stage and object (:func:`~texpose.config.derive_seed`), never sums of the run's seed that overlap."""
    from ..render.spec import MaterialSpec, ObjectSpec, PoseSource, RandomViews

    lo = -10.0 if cfg.pose.views == "upper" else -89.0
    views = RandomViews(distance_mm=tuple(cfg.pose.depth_mm), elevation_deg=(lo, 89.0), inplane_deg=(-45.0, 45.0))
    return replace(render_job(cfg, ds, oid, str(ds.model_path(oid)), None, 0, d),
                   objects=[ObjectSpec(path=str(ds.model_path(oid)), obj_id=oid, material=MaterialSpec(kind="mesh"))],
                   num_frames=cfg.render.cad_frames, seed=derive_seed(cfg.seed, "cad_render", oid),
                   pose=PoseSource(kind="random", random=views))


def cad_renders(run: Run) -> dict[int, Done]:
    """Per object of the pretraining, the CAD renders (none with a given model or cad_frames 0)."""
    cfg, out = run.cfg, {}
    if cfg.pose_model or cfg.render.cad_frames == 0:
        return out
    for oid in cfg.pose.obj_ids:
        name = f"cad_render/obj_{oid:06d}"
        key = {**run.model_base, "job": config_key(replace(cad_render_job(cfg, run.ds, oid, Path()), out_dir=""))}
        job = cad_render_job(cfg, run.ds, oid, run.model_dir(name, key))
        out[oid] = run.model_stage(name, key, lambda d, job=job: render(cfg, job))
    return out


def pretrain(run: Run, cad: dict[int, Done]) -> Done:
    """(1) f_theta on the CAD renders and ray-cast crops of the CAD models, or the given model;
    one of more objects than the run's (``pose_objects``, or a given one) restricted to them."""
    cfg = run.cfg
    if cfg.pose_model:
        key = {**run.base, "pose_model": str(Path(cfg.pose_model).resolve()), "sha": file_hash(cfg.pose_model)}
        return run.stage("pretrain", key, lambda d: given_model(cfg, d))
    key = {**run.model_base, "pose": config_key(cfg.pose), "cad_renders": [cad[o].hash for o in sorted(cad)]}
    if run.models is None and list(cfg.pose.obj_ids) == list(cfg.obj_ids):
        return run.stage("pretrain", key, lambda d: train(cfg, run.ds, cfg.pose, d, _chunks(cad)))
    full = run.model_stage("pose_model", key, lambda d: train(cfg, run.ds, cfg.pose, d, _chunks(cad)))
    return run.stage("pretrain", {**run.base, "pose_model": full.hash},
                     lambda d: restricted(full.result["checkpoint"], list(cfg.obj_ids), d))


def train(cfg: SelfSupConfig, ds: BopDataset, tc, d: Path, chunks: list[str], pretrain: dict | None = None,
          data_root: Path | None = None, split: str = "train_pbr", scenes: list[int] | None = None) -> dict:
    """Train ``tc`` (pretraining or a fine-tune) on ray-cast crops and a BOP dataset: the rendered
    ``chunks`` linked as train_pbr scenes, or ``data_root``/``split``/``scenes``. A fine-tune reuses
    the pretraining's ray-cast crops when they are the same set."""
    from ..pose.run import synth_cache_name, train_pose
    from ..pose.train import load_checkpoint

    if chunks:
        data_root, scenes = _render_dataset(chunks, d / "data")
    if pretrain and tc.num_synth > 0:
        name = synth_cache_name(load_checkpoint(tc.init_checkpoint)["model_config"]["input_size"], tc)
        src = Path(pretrain.get("synth_cache") or "")
        if src.name == name and src.is_file() and not (d / name).exists():
            _link(src, d / name)
    if pretrain and pretrain.get("synth_cache"):  # the clutter backgrounds too (keyed by their settings in the name)
        for src in Path(pretrain["synth_cache"]).parent.glob("clutter_*.npz"):
            if not (d / src.name).exists():
                _link(src, d / src.name)
    ck = train_pose(tc, ds.root, d, data_root, split, scenes, resume=True, progress=cfg.progress)
    return {"checkpoint": str(ck), "synth_cache": str(next(d.glob("synth_crops_*.npz"), ""))}


def given_model(cfg: SelfSupConfig, d: Path) -> dict:
    """The given train-pose checkpoint, restricted to the run's objects if it knows more."""
    return {**restricted(cfg.pose_model, list(cfg.obj_ids), d), "given": True}


def restricted(checkpoint: str | Path, obj_ids: list[int], d: Path) -> dict:
    """A checkpoint and the ray-cast crops beside it (what the fine-tuning reuses) for ``obj_ids``:
    the files themselves when they are its objects, else OUT/pretrain/checkpoint.pt with only
    their heads (:func:`~texpose.pose.train.select_objects`) and only their crops."""
    import torch

    from ..data.io import atomic_path
    from ..pose.bank import CropBank
    from ..pose.train import load_checkpoint, select_objects

    src = Path(checkpoint).resolve()
    ck = load_checkpoint(src)
    cache = next(src.parent.glob("synth_crops_*.npz"), None)
    if list(ck["obj_ids"]) == obj_ids:
        return {"checkpoint": str(src), "synth_cache": str(cache or "")}
    try:
        sub = select_objects(ck, obj_ids)
    except DataError as e:
        raise DataError(f"{src}: {e}") from None
    with atomic_path(d / "checkpoint.pt") as tmp:
        torch.save(sub, tmp)
    if cache is not None:
        CropBank.load(cache).select([ck["obj_ids"].index(o) for o in obj_ids]).save(d / cache.name)
    return {"checkpoint": str(d / "checkpoint.pt"), "synth_cache": str(d / cache.name) if cache else "",
            "selected_from": str(src)}


# ---------------------------------------------------------------- (2) labels of the train images
def labels(run: Run, loop: int, model: Done, bx: Done) -> Done:
    """(2) Poses and masks of the train images: predicted by the model in the boxes ``bx`` (scheme 'gt':
    the GT)."""
    cfg, name = run.cfg, f"loop{loop}/labels"
    if cfg.scheme == "gt":
        key = {**run.base, "scheme": "gt", "train_images": sorted(cfg.train_images)}
        return run.stage(name, key, lambda d: gt_labels(cfg, run.ds, d))
    key = {**run.base, "model": model.hash, "predict": config_key(cfg.predict), "boxes": bx.hash,
           "train_images": sorted(cfg.train_images)}
    return run.stage(name, key, lambda d: predicted_labels(cfg, run.ds, model.result["checkpoint"], bx.result, d))


def write_labels(d: Path, sid: int, per_obj: dict[int, list[tuple[int, np.ndarray, float, np.ndarray]]],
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


def predict(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, ims: list[int], bx: dict, out: Path) -> Path:
    """The model's results CSV (and masks) on these images in the boxes of stage (0) (the detector's,
    or with gt-jitter the jittered GT amodal boxes; nothing else of the labels is read)."""
    from ..data.detections import read_detections
    from ..pose.predict import predict_dataset

    dets = read_detections(bx["detections"]) if bx.get("detections") else None
    return predict_dataset(checkpoint, ds, [cfg.scene_id], out, cfg.split, dets, list(ims), list(cfg.obj_ids),
                           cfg.predict.box_seed, cfg.device, cfg.predict.pose_mode, progress=cfg.progress)


def predicted_labels(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, bx: dict, d: Path) -> dict:
    """The best-scoring prediction per train image and object, with its predicted visible mask."""
    from ..pose.predict import estimates_with_boxes

    path = predict(cfg, ds, checkpoint, cfg.train_images, bx, d / "pred")
    best: dict[tuple[int, int], tuple] = {}
    for e, _, mask_file in estimates_with_boxes(path, d / "pred" / f"{cfg.scene_id:06d}" / "mask_visib_index.json"):
        key = (e.im_id, e.obj_id)
        if key not in best or e.score > best[key][2]:
            best[key] = (e.im_id, e.T_m2c, e.score, read_mask(mask_file))
    per_obj = {oid: [v for (im, o), v in sorted(best.items()) if o == oid] for oid in cfg.obj_ids}
    search = None
    if cfg.predict.search.enabled:
        write_labels(d / "before_search", cfg.scene_id, per_obj, "predicted by f_theta, before the search")
        per_obj, search = searched_labels(cfg, ds, per_obj)
    res = write_labels(d, cfg.scene_id, per_obj, "predicted by f_theta (no labels read)"
                       + (", then searched against the photo with the CAD colours" if search else ""))
    res["results"] = str(path)
    if search:
        res["search"] = search | {"before": str(d / "before_search")}
    return res


def searched_labels(cfg: SelfSupConfig, ds: BopDataset, per_obj: dict) -> tuple[dict, dict]:
    """The labels' poses after the wide-reach search against their photos (texpose.pose.search: CAD colours
    vs photo inside the predicted mask); per object the share of views moved and the mean score gain."""
    from tqdm import tqdm

    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from ..pose.search import search_pose

    scfg = cfg.predict.search
    scene, out, stats = ds.scene(cfg.scene_id, cfg.split), {}, {}
    for oid, items in per_obj.items():
        mesh = load_mesh(ds.model_path(oid))
        if mesh.vertex_colors is None and mesh.texture is None:
            raise DataError(f"{ds.model_path(oid)}: predict.search compares the CAD model's colours with the "
                            "photos, and this model has neither vertex colours nor a texture")
        caster, rng = MeshRaycaster(mesh), np.random.default_rng(derive_seed(cfg.seed, "pose_search", oid))
        out[oid], gains = [], []
        for im, T, score, mask in tqdm(items, desc=f"pose search obj {oid}", disable=not cfg.progress, leave=False):
            r = search_pose(caster, scene.rgb(im), mask, scene.camera(im).cam_K, T, scfg, rng)
            out[oid].append((im, r.T_m2c, score, mask))
            gains.append((r.moved, r.score - r.score0))
        g = np.array(gains, dtype=np.float64).reshape(-1, 2)
        stats[str(oid)] = {"views": len(g), "moved": int(g[:, 0].sum()),
                           "mean_score_gain": float(g[:, 1].mean()) if len(g) else None}
    return out, {"per_object": stats, "config": to_jsonable(scfg)}


def gt_labels(cfg: SelfSupConfig, ds: BopDataset, d: Path) -> dict:
    """UPPER BOUND ONLY (scheme 'gt'): ground-truth poses and z-buffered GT visible masks of the
    train images. This is the only place ground truth feeds training."""
    from ..data.gt_masks import compute_image_masks
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster

    scene = ds.scene(cfg.scene_id, cfg.split)
    H, W = ds.camera.height, ds.camera.width
    casters: dict = {}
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
    return write_labels(d, cfg.scene_id, per_obj, "GROUND TRUTH (upper bound; scheme 'gt')")


def pseudo(run: Run, loop: int, lab: Done) -> Done:
    """(2') Render-and-compare refinement of the predicted poses (silhouette IoU vs the predicted mask)."""
    cfg = run.cfg
    return run.stage(f"loop{loop}/pseudo", {"labels": lab.hash, "pseudo": config_key(cfg.pseudo)},
                     lambda d: pseudo_labels(cfg, run.ds, lab.result, d))


def pseudo_labels(cfg: SelfSupConfig, ds: BopDataset, labels: dict, d: Path) -> dict:
    from tqdm import tqdm

    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from .refine import refine_pose

    scene = ds.scene(cfg.scene_id, cfg.split)
    per_obj, stats = {}, {}
    for oid in cfg.obj_ids:
        lab = labels["per_object"][str(oid)]
        caster = MeshRaycaster(load_mesh(ds.model_path(oid)))
        items, ious = [], []
        for e in tqdm(read_results(lab["poses"]) if lab["n"] else [], desc=f"pseudo-refine obj {oid}",
                      disable=not cfg.progress, leave=False):
            m = read_mask(Path(lab["masks"]) / f"{e.im_id:06d}.png")
            T, i0, i1 = refine_pose(caster, e.T_m2c, scene.camera(e.im_id).cam_K, m, cfg.pseudo)
            items.append((e.im_id, T, e.score, m))
            ious.append((i0, i1))
        per_obj[oid] = items
        a = np.array(ious).reshape(-1, 2)
        stats[str(oid)] = {"iou_before": float(a[:, 0].mean()) if len(a) else None,
                           "iou_after": float(a[:, 1].mean()) if len(a) else None}
    res = write_labels(d, cfg.scene_id, per_obj, "pseudo poses: predictions refined by render-and-compare")
    res["refine"] = stats
    return res


# ---------------------------------------------------------------- (3) texture + bake
def texture(run: Run, loop: int, oid: int, lab: Done) -> Done:
    """(3) The texture learned from the labels and baked into a textured mesh."""
    from .learn_bake import BakeInputs, LearnBakeConfig, run_learn_bake

    cfg, name = run.cfg, f"loop{loop}/texture/obj_{oid:06d}"
    lo = lab.result["per_object"][str(oid)]
    inp = BakeInputs(dataset=cfg.dataset, scene_id=cfg.scene_id, obj_id=oid, out=str(run.dir(name)),
                     split=cfg.split, poses=lo["poses"], masks=lo["masks"])
    lbc = LearnBakeConfig(texture=cfg.texture, bake=cfg.bake, device=cfg.device, seed=cfg.seed, resume=True)

    def learn(d: Path) -> dict:
        if lo["n"] == 0:
            raise DataError(f"object {oid}: no train image with a pose and a non-empty mask to learn the texture from")
        r = run_learn_bake(inp, lbc).report
        ref = r.get("pose_refinement", {})
        return {"model": str(d / f"obj_{oid:06d}.ply"), "psnr_train_views_db": r.get("psnr_train_views_db"),
                "n_views": r.get("n_views"), "poses_refined": ref.get("poses"),
                "refinement": {k: ref.get(k) for k in ("median_rot_deg", "median_trans_mm", "dropped_im_ids")}}
    return run.stage(name, {**run.base, "labels": lab.hash, "learn_bake": config_key({"inputs": inp, "config": lbc})},
                     learn)


# ---------------------------------------------------------------- (4) render
def render_job(cfg: SelfSupConfig, ds: BopDataset, oid: int, model: str, poses_csv: str | None, loop: int, d: Path):
    """N' views of ``model`` with its texture partly unlit, at poses matched to the labels."""
    from ..render.spec import CameraSpec, JobSpec, MaterialSpec, ObjectSpec, PoseSource, RecipeSpec

    r, scene, cam = cfg.render, ds.scene(cfg.scene_id, cfg.split), ds.camera
    if poses_csv and str(poses_csv).endswith(".json"):  # refined poses, scene_gt format
        ims = sorted(read_scene_gt(poses_csv))
    else:
        ims = sorted({e.im_id for e in read_results(poses_csv)}) if poses_csv else None
    if cam is None:
        raise DataError(f"{ds.root / 'camera.json'}: needed for the render resolution")
    if not cam.has_K:
        raise DataError(f"{ds.root / 'camera.json'}: needs fx, fy, cx, cy for the full-image render camera "
                        f"(this dataset has a cam_K per image only)")
    return JobSpec(
        objects=[ObjectSpec(path=model, obj_id=oid, material=MaterialSpec(kind="texture", emission=tuple(r.emission)))],
        out_dir=str(d / "bop"), num_frames=r.frames, seed=derive_seed(cfg.seed, "render", loop, oid), shards=1,
        workers=1, split="train_pbr",
        pose=PoseSource(kind="match", scene_gt=poses_csv, scene_camera=str(scene.path / "scene_camera.json"),
                        im_ids=ims, rot_deg=r.rot_deg, lateral_mm=r.lateral_mm, depth_frac=r.depth_frac),
        camera=CameraSpec(cam_K=cam.K.reshape(-1).tolist(), width=cam.width, height=cam.height),
        crop=r.crop, recipe=RecipeSpec(name=r.recipe, images=r.backgrounds, params={"occluders": list(r.occluders)}),
        render=r.settings())


def render(cfg: SelfSupConfig, job) -> dict:
    """Run a Blender job (:func:`render_job`, :func:`cad_render_job`); its chunks are BOP scenes."""
    from ..render.runner import run_job

    out = run_job(job, workers=1, threads=cfg.threads, progress=cfg.progress)
    chunks = sorted(p for p in (Path(out) / job.split).iterdir() if p.is_dir())
    return {"bop": str(out), "split": job.split, "chunks": [str(c) for c in chunks], "frames": job.num_frames}


def matched_poses(cfg: SelfSupConfig, oid: int, tex: Done, lab: Done) -> str:
    """The poses stage (4) renders at: the labels', or the texture stage's refined ones (the matched
    distribution) with render.poses 'refined' when it refined them."""
    if cfg.render.poses == "refined" and tex.result.get("poses_refined"):
        return tex.result["poses_refined"]
    return lab.result["per_object"][str(oid)]["poses"]


def textured_renders(run: Run, loop: int, oid: int, tex: Done, lab: Done) -> Done | None:
    """(4) N' Blender views of the baked model, poses matched to the labels (exact labels); None with
    render.frames 0 (the default: stage (5) ray casts the baked model itself)."""
    cfg, name = run.cfg, f"loop{loop}/render/obj_{oid:06d}"
    if cfg.render.frames == 0:
        return None
    job = render_job(cfg, run.ds, oid, tex.result["model"], matched_poses(cfg, oid, tex, lab), loop, run.dir(name))
    key = {**run.base, "job": config_key(job), "texture": tex.hash, "labels": lab.hash}
    return run.stage(name, key, lambda d: render(cfg, job))


# ---------------------------------------------------------------- (5) fine-tune
def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(Path(src).resolve())


def _chunks(*renders: dict[int, Done]) -> list[str]:
    """The rendered chunks (BOP scene folders) of render stages {obj_id: Done}."""
    return [c for r in renders for oid in sorted(r) for c in r[oid].result["chunks"]]


def _render_dataset(chunks: list[str], data: Path) -> tuple[Path, list[int]]:
    """A BOP dataset root whose train_pbr scenes link the given rendered chunks, and their ids."""
    for k, c in enumerate(chunks):
        _link(Path(c), data / "train_pbr" / f"{k:06d}")
    return data, list(range(len(chunks)))


def cad_textures(run: Run) -> dict[int, Done]:
    """Scheme cad's 'texture' of each object: its CAD model itself (the control of what the fine-tuning gives
    without a learned texture)."""
    out = {}
    for oid in run.cfg.obj_ids:
        path = str(run.ds.model_path(oid))
        out[oid] = Done({"model": path}, key_hash({"cad_model": path, "sha": file_hash(path)}))
    return out


def finetune_on_renders(run: Run, loop: int, model: Done, pre: Done, renders: dict[int, Done | None],
                        cad: dict[int, Done], textures: dict[int, Done] | None = None) -> Done:
    """(5) f_theta fine-tuned on ray-cast crops of the baked models ``textures`` (finetune.textured_crops, the
    pretraining's recipe), their Blender renders (render.frames; None where there are none), and the CAD
    renders and ray-cast CAD crops, if asked (finetune.cad_renders, finetune.synth_crops)."""
    cfg = run.cfg
    renders = {o: r for o, r in renders.items() if r is not None}
    textures = textures or {}
    learned = cfg.scheme != "cad"  # the control's "texture" is the CAD colours, lit as in pretraining
    tc = cfg.finetune_pose(model.result["checkpoint"], [textures[o].result["model"] for o in cfg.obj_ids]
                           if textures else None, learned)
    key = {**run.base, "init": model.hash, "pose": config_key(tc), "finetune": config_key(cfg.finetune),
           "renders": [renders[o].hash for o in sorted(renders)]}
    if tc.textured_models:
        key["textures"] = [textures[o].hash for o in cfg.obj_ids]
    use_cad = cad if cfg.finetune.cad_renders else {}
    if use_cad:  # only when on: runs without it keep their cached fine-tuning
        key["cad_renders"] = [cad[o].hash for o in sorted(cad)]
    return run.stage(f"loop{loop}/finetune", key,
                     lambda d: train(cfg, run.ds, tc, d, _chunks(renders, use_cad), pre.result))


def finetune_on_pseudo(run: Run, loop: int, model: Done, pre: Done, ps: Done) -> Done:
    """(5') f_theta fine-tuned on the real train crops with the pseudo poses as labels (no texture)."""
    cfg = run.cfg
    tc = cfg.finetune_pose(model.result["checkpoint"])
    key = {**run.base, "init": model.hash, "pose": config_key(tc), "finetune": config_key(cfg.finetune),
           "pseudo": ps.hash}

    def fn(d: Path) -> dict:
        root = pseudo_dataset(cfg, run.ds, ps.result, d / "data")
        return train(cfg, run.ds, tc, d, [], pre.result, root, "pseudo", [cfg.scene_id])
    return run.stage(f"loop{loop}/finetune", key, fn)


def pseudo_dataset(cfg: SelfSupConfig, ds: BopDataset, pseudo: dict, root: Path) -> Path:
    """A BOP dataset (split 'pseudo') of the train images whose scene_gt holds the pseudo poses and
    whose mask_visib holds the predicted masks (links to the real images)."""
    scene = ds.scene(cfg.scene_id, cfg.split)
    sd = root / "pseudo" / f"{cfg.scene_id:06d}"
    sd.mkdir(parents=True, exist_ok=True)
    for name in ("rgb", "gray"):
        if (scene.path / name).is_dir():
            _link(scene.path / name, sd / name)
    _link(scene.path / "scene_camera.json", sd / "scene_camera.json")
    gts: dict[int, list[GTPose]] = {}
    for oid in cfg.obj_ids:
        lab = pseudo["per_object"][str(oid)]
        for e in (read_results(lab["poses"]) if lab["n"] else []):
            lst = gts.setdefault(e.im_id, [])
            _link(Path(lab["masks"]) / f"{e.im_id:06d}.png", sd / "mask_visib" / f"{e.im_id:06d}_{len(lst):06d}.png")
            lst.append(GTPose(oid, e.T_m2c))
    if not gts:
        raise DataError("pseudo labels: no instance to train on")
    write_scene_gt(sd / "scene_gt.json", gts)
    return root


# ---------------------------------------------------------------- (6) evaluation
def evaluation(run: Run, name: str, model: Done, bx: Done) -> Done:
    """(6) The model's predictions on the test images in the boxes ``bx``, evaluated (and depth-calibrated)."""
    from ..eval.evaluate import METRICS_VERSION

    cfg = run.cfg
    key = {**run.base, "model": model.hash, "test_images": sorted(cfg.test_images),
           "predict": config_key(cfg.predict), "boxes": bx.hash, "eval": config_key(cfg.eval),
           "metrics": METRICS_VERSION,
           "calibration_images": sorted(cfg.train_images) if cfg.eval.depth_calibration else None}
    return run.stage(f"eval/{name}", key, lambda d: evaluate(cfg, run.ds, model.result["checkpoint"], bx.result, d))


def evaluate(cfg: SelfSupConfig, ds: BopDataset, checkpoint: str, bx: dict, d: Path) -> dict:
    """Predict on the test images and evaluate; with ``eval.depth_calibration`` also fit the model's
    depth factor on the (unlabelled) train images and evaluate the test estimates scaled by it."""
    from ..data.io import write_json
    from ..eval.evaluate import EvalConfig, load_eval_points
    from ..eval.evaluate import evaluate as score
    from ..pose.calibrate import fit_depth_calibration
    from ..pose.predict import estimates_with_boxes

    def scored(ests: list[PoseEstimate], path: Path) -> dict:
        rep = score(ds, ests, EvalConfig(split=cfg.split, scene_ids=[cfg.scene_id], im_ids=list(cfg.test_images),
                                         obj_ids=list(cfg.obj_ids), bop19=True), str(path))
        curves = {str(k): [np.asarray(th).tolist(), np.asarray(r).tolist()] for k, (th, r) in rep.curves.items()}
        return {"results": str(path), "metrics": rep.to_json(), "curves": curves, "table": rep.table()}

    path = predict(cfg, ds, checkpoint, cfg.test_images, bx, d / "pred")
    ests = read_results(path)
    res = scored(ests, path)
    write_json(d / "metrics.json", res["metrics"])
    if cfg.eval.depth_calibration:
        tr = predict(cfg, ds, checkpoint, cfg.train_images, bx, d / "calib_pred")  # no labels read: boxes and images
        pairs = [(e, box) for e, box, _ in
                 estimates_with_boxes(tr, d / "calib_pred" / f"{cfg.scene_id:06d}" / "mask_visib_index.json")]
        scene = ds.scene(cfg.scene_id, cfg.split)
        cal = fit_depth_calibration(pairs, {oid: load_eval_points(ds, oid) for oid in cfg.obj_ids},
                                    {im: scene.camera(im).cam_K for im in cfg.train_images},
                                    cfg.eval.calibration_min_images)
        cal.save(d / "calibration.json")
        fixed, cal_path = cal.apply(ests), d / "pred" / "results_calibrated.csv"
        write_results(cal_path, fixed)
        res["calibrated"] = {**scored(fixed, cal_path), "calibration": cal.to_json()}
        write_json(d / "metrics_calibrated.json", res["calibrated"]["metrics"])
    return res
