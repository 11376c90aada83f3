"""The self-supervision loop's typed config: one tree, a sub-config per stage.

The run-wide keys (data, scheme, device, threads, seed) sit at the top; each stage reads its
own sub-config, and the sub-configs *are* the stage configs (``pose`` is the
:class:`~texpose.pose.config.PoseTrainConfig` of pretraining, ``texture`` the texture
learner's :class:`~texpose.texture.config.LearnConfig`, ``bake`` the
:class:`~texpose.bake.bake.BakeConfig`, ``render`` Blender's
:class:`~texpose.render.spec.RenderSettings` plus what the loop's jobs vary, ...), so every
default is declared once, in the stage's own config; the loop's sizes are the presets below.
Keys are dotted: ``texpose selfsup ... --set render.samples=64 --set pose.minutes=30``, or in a
``texpose run CONFIG`` file (YAML/JSON; relative paths are relative to the file; id lists are
lists, "3,8,17" strings, or files of ids)::

    dataset: ../shared/data/lmo
    scene_id: 2
    obj_ids: [9]
    train_images: train_ids.txt
    test_images: test_ids.txt
    out: runs/selfsup_duck
    scheme: texpose          # or pseudo, gt
    pose: {minutes: 15}
    render: {frames: 1000, samples: 8}

Default sizes fit one loop for one object in about an hour on 2 CPU cores (threads=1 per
process, measured in benchmarks/selfsup.py); ``benchmarks/selfsup.py --preset gpu`` holds
larger ones:

===========================  ===========  ================================================
key                          CPU default  larger settings for a GPU (``device: cuda``)
===========================  ===========  ================================================
pose.num_synth               3000         4000 ray-cast crops per object (256 px: 0.5 GB each)
render.cad_frames            0            Blender renders of the CAD model for pretraining (its own colours)
pose.model.input_size/width  64 / 32      128 / 64 (or 256 / 64, GDR-Net's crop)
pose.iterations              6000         30000 (``pose.minutes`` sets a wall-clock budget instead)
texture.pretrain.iters       600          50000 (official E_pre)
texture.train.iters          600          20000-138000 (official duck: ~138k)
bake.resolution              512          1024
finetune.textured_crops      3000         4000 ray-cast crops of the baked model per object (N')
render.frames                0            2000 Blender renders of it besides (the official code: 1869 views)
render.crop.size             128          256
render.samples               8            32 with ``render.denoise: oidn``
render.occluders             [0, 2]       primitives in front of the object per render
render.emission              [0.5, 1.0]   share of the baked texture shown as unlit radiance
finetune.iterations          2000         10000
===========================  ===========  ================================================

Blender renders on the CPU here; on a GPU machine set ``render.device: cuda`` (or optix).
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..bake.bake import EXPORT_FORMATS, BakeConfig, resolution_problem
from ..bake.export import GLB_FRAMES
from ..config import ConfigError, default_of, expand_dotted, from_dict, load_mapping, merge
from ..pose.config import PoseTrainConfig, pose_recipe
from ..pose.detector.config import DetectConfig, DetectorTrainConfig
from ..pose.search import PoseSearchConfig
from ..render.spec import CropSpec, JobError, JobSpec, ObjectSpec, PoseSource, RecipeSpec, RenderSettings
from ..texture.config import LearnConfig, PretrainConfig, TextureConfig
from .refine import RefineConfig

SCHEMES = ("texpose", "pseudo", "gt", "cad")
BOXES = ("detector", "gt-jitter")
POSE_MODES = ("pnp", "head", "hybrid")
RENDER_POSES = ("refined", "labels")
# the choices the texture field and the bake check when they are built (texpose.texture.field,
# texpose.bake.bake): checked here too, so that a typo fails before hours of pretraining
TEXTURE_ENCODINGS = ("pe", "hashgrid", "pe+hashgrid")
STATIC_COLOURS = ("volume", "surface")
BAKE_UNSEEN = ("cad", "nearest")
BAKE_SUPERSAMPLE_MODES = ("full", "edges")


@dataclass
class PredictConfig:
    """(2, 6) How the estimator is applied to the real images (labels, calibration, evaluation)."""

    pose_mode: str = "hybrid"   # pnp | head | hybrid (head and hybrid need pose.model.patch_pnp)
    boxes: str = "detector"     # detector: a 2D detector trained on renders (detector, or stage (0));
                                # gt-jitter: GT amodal boxes with a fixed jitter (benchmark only: a label)
    box_seed: int = 0           # seed of the jittered GT boxes (the same boxes for every method)
    detect: DetectConfig = field(default_factory=DetectConfig)  # peaks, NMS, top-k of the detector
    # (2) only: a wide-reach render-and-compare search of each training photo's predicted pose, CAD colours
    # against the photo inside the predicted mask (texpose.pose.search). Off by default: it needs CAD colours
    # with a pattern (the selfsup demo's: labels 17.4 -> 6.3 deg median rotation error at seed 0, 17.2 -> 7.9 at 1);
    # on LM-O's photos it doubled the labels' translation error (duck 17.3 -> 38.8 mm, can 84.9 -> 101.6, ape
    # 28.4 -> 54.4) and worsened the can's rotation (39.2 -> 63.8 deg; docs/experiments.md, 2026-12-25)
    search: PoseSearchConfig = field(default_factory=PoseSearchConfig)


def _loop_crops() -> CropSpec:
    return CropSpec(enabled=True, pad_scale=2.0, scale_jitter=0.1, shift_jitter=0.05)


@dataclass
class RenderStageConfig(RenderSettings):
    """(1, 4) The loop's Blender jobs: the CAD model with its own colours for pretraining, and the
    baked model at poses matched to the labels. Cycles settings are RenderSettings' fields
    (``render.samples``, ``render.denoise``, ``render.device``, ...)."""

    coords: bool = False                  # the loop reads no xyz / NOCS maps
    # (4) N' Blender views of the baked model per object and loop, beside the ray-cast crops of it
    # (finetune.textured_crops); 0: none, the default, so that (b)'s data is (a)'s but for the texture
    frames: int = 0
    cad_frames: int = 0                   # Blender views of the CAD model per object for pretraining (0: none, the
                                          # CPU recipe trains on ray-cast crops alone)
    crop: CropSpec = field(default_factory=_loop_crops)  # zoomed crops of pad_scale x the projected box
    recipe: str = "hdri"                  # hdri | images | room | plain | black (texpose/render/blender_scenes/)
    backgrounds: str | None = None        # folder of photos (recipe 'images', room textures)
    occluders: tuple[int, int] = (0, 2)   # random primitives in front of the object per frame (LM-O occlusion)
    emission: tuple[float, float] = (0.5, 1.0)  # share of the baked texture shown unlit (it holds real shading)
    rot_deg: float = default_of(PoseSource, "rot_deg")  # perturbation of the matched predicted poses
    # where the matched poses come from (RENDER_POSES): 'refined' (the texture stage's
    # poses_refined.json when it refined them) or 'labels' (the predicted poses as they are)
    poses: str = "refined"
    lateral_mm: float = default_of(PoseSource, "lateral_mm")
    depth_frac: float = default_of(PoseSource, "depth_frac")

    def settings(self) -> RenderSettings:
        """The Cycles settings alone (what a JobSpec's ``render`` holds)."""
        return RenderSettings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(RenderSettings)})


@dataclass
class FinetuneConfig:
    """(5) Fine-tuning: the pretraining's settings (``pose.*``) with lr 1e-4, frozen batch-norm
    statistics and these budgets."""

    minutes: float | None = None          # a wall-clock budget instead of iterations
    iterations: int = 2000                # 5-15 min on 2 cores
    # ray-cast crops of the baked model per object, drawn as the pretraining's CAD crops are (the recipe's light,
    # highlights, colour jitter, clutter and augmentation; pose.*): (b) differs from (a) in the texture alone
    textured_crops: int = 3000
    # the share of the baked texture shown unlit in those crops, U(lo, hi) (render.emission is Blender's alike): the
    # texture holds the photos' light, and lit again it is darker than the photos. On the LM-O duck (0.5, 1.0)
    # sharpened rotations (13.1 -> 12.8 deg, proj-2D 52.5 -> 55.7 %) but raised the depth error (1.50 -> 1.81 %):
    # ADD(-S) 29.5 -> 19.7 %, AR 62.3 -> 60.7 (docs/experiments.md, 2026-12-25), so it is off by default
    textured_emission: tuple[float, float] = (0.0, 0.0)
    synth_crops: int | None = 0           # ray-cast CAD crops per object mixed in; None: pose.num_synth (reused)
    cad_renders: bool = False             # texpose, gt: also mix in the pretraining renders of the CAD model


@dataclass
class EvalStageConfig:
    """(6) Evaluation of the models before and after self-supervision on the test images."""

    depth_calibration: bool = True        # also report each model with its label-free depth factor
    calibration_min_images: int = 20      # fewer train images with a pose: factor 1 (median SE ~7.5 % / sqrt(n))


@dataclass
class ReportConfig:
    overlay_frames: int = 4               # test images drawn with GT, before and after


def _loop_pose() -> PoseTrainConfig:
    """The loop's estimator: texpose train-pose's CPU recipe (:func:`~texpose.pose.config.pose_recipe`:
    the Patch-PnP head, 3000 ray-cast crops from the upper hemisphere) for one object's run, so
    6000 iterations (the duck alone at 6000: 24.6 % ADD(-S) on LM-O's photos, benchmarks/pose_heldout.py;
    13-45 min on 2 cores at 70-250 crops/s). The budget is iterations, so results do not depend on the machine."""
    return replace(pose_recipe("cpu"), iterations=6000)


def _loop_texture() -> LearnConfig:
    return LearnConfig(pretrain=PretrainConfig(iters=600), train=TextureConfig(iters=600))


@dataclass
class SelfSupConfig:
    """Everything one self-supervision run needs (see the module docstring for sizes)."""

    # data
    dataset: str
    scene_id: int
    obj_ids: list[int]
    train_images: list[int]
    test_images: list[int]
    out: str
    split: str = "test"
    # method and run
    scheme: str = "texpose"              # texpose | pseudo (pseudo-pose self-training) | gt (upper bound) |
                                         # cad (control: the same fine-tuning with the CAD colours as the texture)
    loops: int = 1                       # repeats of stages 2-5, each from the last fine-tuned model
    pose_model: str | None = None        # skip pretraining: a train-pose checkpoint that knows these objects
                                         # (one of more objects, e.g. of the whole dataset, is restricted to them)
    pose_objects: list[int] | None = None  # objects the pretrained model learns (e.g. all of the dataset's,
                                         # so runs of other objects reuse it); None: obj_ids
    models_dir: str | None = None        # keep the pretraining (CAD renders + model) here, by its key, shared
                                         # by every run that pretrains the same way; None: in OUT
    detector: str | None = None          # a train-detector checkpoint of (at least) obj_ids; None: stage (0)
                                         # trains one on scene renders (detect.*), shared through models_dir
    device: str = "cpu"                  # torch device of every stage (Blender's: render.device)
    threads: int = 1                     # torch / OpenCV / Blender threads
    seed: int = 0
    progress: bool = True
    # the stages
    detect: DetectorTrainConfig = field(default_factory=DetectorTrainConfig)  # (0) the detector
    pose: PoseTrainConfig = field(default_factory=_loop_pose)            # (1) pretraining
    predict: PredictConfig = field(default_factory=PredictConfig)        # (2) labels, (6) evaluation
    pseudo: RefineConfig = field(default_factory=RefineConfig)           # (2') scheme pseudo
    texture: LearnConfig = field(default_factory=_loop_texture)          # (3) texture learning
    bake: BakeConfig = field(default_factory=lambda: BakeConfig(resolution=512))  # (3) atlas
    render: RenderStageConfig = field(default_factory=RenderStageConfig)  # (1, 4) Blender renders
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)     # (5)
    eval: EvalStageConfig = field(default_factory=EvalStageConfig)       # (6)
    report: ReportConfig = field(default_factory=ReportConfig)

    def resolved(self) -> "SelfSupConfig":
        """A validated copy whose stage configs carry the run-wide settings (RUN_OWNED): what
        the stages run, the cache keys hash and run_info records."""
        c = copy.deepcopy(self)
        pre = list(c.pose_objects or c.obj_ids)
        c.pose = replace(c.pose, obj_ids=pre, device=c.device, seed=c.seed, threads=c.threads,
                         model=replace(c.pose.model, num_objects=len(pre)))
        c.detect = replace(c.detect, obj_ids=pre, device=c.device, seed=c.seed, threads=c.threads,
                           model=replace(c.detect.model, num_classes=len(pre)))
        c.texture = c.texture.with_run(c.device, c.seed, c.progress)
        c.bake = replace(c.bake, progress=c.progress)
        c.render = replace(c.render, threads=c.threads or 0)
        return c.validate()

    def finetune_pose(self, init_checkpoint: str, textured_models: list[str] | None = None,
                      learned: bool = True) -> PoseTrainConfig:
        """(5)'s training config: the pretraining's, with the fine-tuning budgets, from ``init_checkpoint``, on
        ``finetune.textured_crops`` ray-cast crops of each of ``textured_models`` (one per object: the baked ones,
        ``learned``: shown partly unlit, finetune.textured_emission; else lit as the CAD crops are)."""
        from ..pose.config import fine_tune_config

        ft = self.finetune
        n = self.pose.num_synth if ft.synth_crops is None else ft.synth_crops
        tex = list(textured_models or []) if ft.textured_crops > 0 else []
        # the run's objects (stage (1) restricts a model of more); no scene renders: the loop's
        # fine-tuning mixes its renders with the ray-cast crops only
        return fine_tune_config(replace(self.pose, obj_ids=list(self.obj_ids), minutes=ft.minutes,
                                        iterations=ft.iterations, num_synth=n, textured_models=tex,
                                        num_textured=ft.textured_crops if tex else self.pose.num_textured,
                                        textured_emission=tuple(ft.textured_emission) if tex and learned
                                        else self.pose.textured_emission,
                                        model=replace(self.pose.model, num_objects=len(self.obj_ids)),
                                        scenes=replace(self.pose.scenes, frames=0)), init_checkpoint)

    def validate(self, where: str = "config") -> "SelfSupConfig":
        errs = _errors(self)
        if errs:
            raise ConfigError(f"{where}: invalid self-supervision config:\n  - " + "\n  - ".join(errs))
        return self


def _errors(c: SelfSupConfig) -> list[str]:
    """Every problem of the config that a stage would otherwise find only when it runs (hours in)."""
    errs = []
    if c.seed < 0:  # numpy's SeedSequence, which every stream derives from (texpose.config.derive_seed)
        errs.append(f"seed: must be >= 0, got {c.seed}")
    if c.scheme not in SCHEMES:
        errs.append(f"scheme: {c.scheme!r} not in {SCHEMES}")
    if not c.obj_ids:
        errs.append("obj_ids: at least one object is needed")
    if len(set(c.obj_ids)) != len(c.obj_ids):
        errs.append(f"obj_ids: duplicates in {c.obj_ids}")
    for name in ("train_images", "test_images"):
        if not getattr(c, name):
            errs.append(f"{name}: empty")
    overlap = sorted(set(c.train_images) & set(c.test_images))
    if overlap:
        errs.append(f"train_images and test_images overlap: {overlap[:10]}")
    if c.loops < 1:
        errs.append(f"loops: must be >= 1, got {c.loops}")
    if c.threads is not None and c.threads < 1:
        errs.append(f"threads: must be >= 1, got {c.threads}")
    if c.predict.boxes not in BOXES:
        errs.append(f"predict.boxes: {c.predict.boxes!r} not in {', '.join(BOXES)}")
    if c.predict.pose_mode not in POSE_MODES:
        errs.append(f"predict.pose_mode: {c.predict.pose_mode!r} not in {', '.join(POSE_MODES)}")
    if c.predict.pose_mode != "pnp" and not c.pose.model.patch_pnp and c.pose_model is None:
        errs.append(f"predict.pose_mode {c.predict.pose_mode!r} needs pose.model.patch_pnp: true")
    if c.pose.views not in ("sphere", "upper"):
        errs.append(f"pose.views: {c.pose.views!r} not in sphere, upper")
    if c.pose_objects is not None and not set(c.obj_ids) <= set(c.pose_objects):
        errs.append(f"pose_objects: must hold every object of obj_ids, {sorted(set(c.obj_ids) - set(c.pose_objects))} "
                    f"missing from {c.pose_objects}")
    if c.pose_objects is not None and len(set(c.pose_objects)) != len(c.pose_objects):
        errs.append(f"pose_objects: duplicates in {c.pose_objects}")
    if c.pose_model is None and c.pose.num_synth < 1:
        errs.append("pose.num_synth: must be >= 1 to pretrain (or give pose_model)")
    if c.eval.calibration_min_images < 1:
        errs.append(f"eval.calibration_min_images: must be >= 1, got {c.eval.calibration_min_images}")
    return errs + _render_errors(c) + _texture_errors(c.texture) + _bake_errors(c.bake)


def _render_errors(c: SelfSupConfig) -> list[str]:
    """What stages (1), (4) and (5) check of their Blender jobs and training views."""
    errs = []
    r = c.render
    if r.cad_frames < 0:
        errs.append(f"render.cad_frames: must be >= 0, got {r.cad_frames}")
    if r.frames < 0 or c.finetune.textured_crops < 0:
        errs.append(f"render.frames and finetune.textured_crops: must be >= 0, got {r.frames}, "
                    f"{c.finetune.textured_crops}")
    elif c.scheme in ("texpose", "gt") and r.frames + c.finetune.textured_crops < 1:
        errs.append("finetune.textured_crops and render.frames are both 0: stage (5) would fine-tune on no "
                    "view of the learned texture")
    if c.scheme == "cad" and c.finetune.textured_crops < 1:
        errs.append("scheme cad: fine-tunes on ray-cast crops of the CAD model, finetune.textured_crops must be >= 1")
    if not 0.0 <= c.finetune.textured_emission[0] <= c.finetune.textured_emission[1] <= 1.0:
        errs.append(f"finetune.textured_emission: need 0 <= lo <= hi <= 1, got {list(c.finetune.textured_emission)}")
    if c.finetune.synth_crops is not None and c.finetune.synth_crops < 0:
        errs.append(f"finetune.synth_crops: must be >= 0 (or null: pose.num_synth), got {c.finetune.synth_crops}")
    if not 0 <= r.occluders[0] <= r.occluders[1] <= 8:
        errs.append(f"render.occluders: need 0 <= lo <= hi <= 8, got {list(r.occluders)}")
    if not 0.0 <= r.emission[0] <= r.emission[1] <= 1.0:
        errs.append(f"render.emission: need 0 <= lo <= hi <= 1, got {list(r.emission)}")
    if r.poses not in RENDER_POSES:
        errs.append(f"render.poses: {r.poses!r} not in {', '.join(RENDER_POSES)}")
    try:  # Cycles settings, crops and recipe as a render job checks them, before any work
        JobSpec(objects=[ObjectSpec("model.ply", 1)], out_dir=".", crop=r.crop, render=r.settings(),
                recipe=RecipeSpec(name=r.recipe, images=r.backgrounds)).validate(check_files=False)
    except JobError as e:  # its messages name the job's keys: say the loop's
        for line in str(e).splitlines()[1:]:
            msg = line.strip()[2:].replace("recipe.name", "recipe").replace("recipe.images", "backgrounds")
            errs.append(msg if msg.startswith("render.") else f"render.{msg}")
    return errs


def _texture_errors(t: LearnConfig) -> list[str]:
    """What the texture field and trainer check when stage (3) builds them."""
    errs = []
    for key, enc, col in (("texture.pretrain.field", t.pretrain.field.texture_encoding, t.pretrain.field.static_colour),
                          ("texture.train", t.train.texture_encoding, t.train.static_colour)):
        if enc not in TEXTURE_ENCODINGS:
            errs.append(f"{key}.texture_encoding: {enc!r} not in {', '.join(TEXTURE_ENCODINGS)}")
        if col not in STATIC_COLOURS:
            errs.append(f"{key}.static_colour: {col!r} not in {', '.join(STATIC_COLOURS)}")
    w = t.train.vgg19_weights
    if t.train.use_reg and w is not None and not Path(w).is_file():
        errs.append(f"texture.train.vgg19_weights: {w}: file not found")
    return errs


def _bake_errors(b: BakeConfig) -> list[str]:
    """What the bake and its export check when stage (3) bakes (texpose.bake.bake, texpose.bake.export)."""
    errs = []
    if b.unseen not in BAKE_UNSEEN:
        errs.append(f"bake.unseen: {b.unseen!r} not in {', '.join(BAKE_UNSEEN)}")
    if b.supersample_mode not in BAKE_SUPERSAMPLE_MODES:
        errs.append(f"bake.supersample_mode: {b.supersample_mode!r} not in {', '.join(BAKE_SUPERSAMPLE_MODES)}")
    unknown = sorted(set(b.formats) - set(EXPORT_FORMATS))
    if unknown:
        errs.append(f"bake.formats: unknown {unknown}; valid: {', '.join(EXPORT_FORMATS)}")
    if "ply" not in b.formats:  # stage (3) scores and stage (4) renders OUT/obj_XXXXXX.ply
        errs.append(f"bake.formats: the loop needs 'ply' (the baked BOP model it renders), got {list(b.formats)}")
    if b.glb_frame not in GLB_FRAMES:
        errs.append(f"bake.glb_frame: {b.glb_frame!r} not in {', '.join(GLB_FRAMES)}")
    if b.resolution is not None and (why := resolution_problem(b.resolution)):  # the bake's own limits, hours earlier
        errs.append(f"bake.resolution: {why} (or null: from the views)")
    if b.supersample < 1:
        errs.append(f"bake.supersample: must be >= 1, got {b.supersample}")
    if b.padding < 0:
        errs.append(f"bake.padding: must be >= 0, got {b.padding}")
    return errs


#: keys of the stage configs that the run sets from its own (top-level) keys
RUN_OWNED = {
    **{f"pose.{k}": f"set by the run's top-level {k}" for k in ("device", "seed", "threads")},
    "pose.obj_ids": "set by the run's top-level pose_objects (or obj_ids)",
    "pose.model.num_objects": "one head per object of pose_objects (or obj_ids)",
    "pose.fine_tune": "fine-tuning is stage (5): finetune.*",
    "pose.init_checkpoint": "the pretrained model is pose_model (or stage (1)'s)",
    "pose.textured_models": "stage (5) fine-tunes on the baked models: finetune.textured_crops",
    "pose.num_textured": "stage (5)'s: finetune.textured_crops",
    "pose.textured_emission": "stage (5)'s: finetune.textured_emission",
    **{f"detect.{k}": f"set by the run's top-level {k}" for k in ("device", "seed", "threads")},
    "detect.obj_ids": "set by the run's top-level pose_objects (or obj_ids)",
    "detect.model.num_classes": "one heat map per object of pose_objects (or obj_ids)",
    **{f"texture.{s}.{k}": f"set by the run's top-level {k}" for s in ("pretrain", "train")
       for k in ("device", "seed", "progress")},
    "bake.progress": "set by the run's top-level progress",
    "render.threads": "set by the run's top-level threads",
    "render.crop.enabled": "the loop renders zoomed crops",
    "render.crop.target": "the loop renders one object",
}
#: keys that hold paths (relative to a config file's folder)
PATH_KEYS = ("dataset", "out", "pose_model", "models_dir", "detector", "detect.scenes.cache_dir",
             "detect.scenes.backgrounds", "render.backgrounds", "pose.augment.background_dir",
             "pose.scenes.cache_dir", "pose.scenes.backgrounds",
             "texture.train.vgg19_weights")
#: keys of the flat config of earlier versions, and where they live now
RENAMED = {
    "box_seed": "predict.box_seed", "pose_mode": "predict.pose_mode", "input_size": "pose.model.input_size",
    "width": "pose.model.width", "patch_pnp": "pose.model.patch_pnp", "synth_crops": "pose.num_synth",
    "views": "pose.views", "depth_mm": "pose.depth_mm", "pretrain_renders": "render.cad_frames",
    "pretrain_minutes": "pose.minutes", "pretrain_iterations": "pose.iterations", "batch_size": "pose.batch_size",
    "texture_pretrain_iters": "texture.pretrain.iters", "texture_iters": "texture.train.iters",
    "texture_crop_size": "texture.crop_size", "texture_batch_images": "texture.train.batch_images",
    "texture_width": "texture.pretrain.field.geo_width and .head_width", "use_adv": "texture.train.use_adv",
    "use_reg": "texture.train.use_reg", "bake_resolution": "bake.resolution", "renders": "render.frames",
    "render_size": "render.crop.size", "render_pad": "render.crop.pad_scale", "render_samples": "render.samples",
    "render_denoise": "render.denoise", "render_device": "render.device", "recipe": "render.recipe",
    "backgrounds": "render.backgrounds", "render_rot_deg": "render.rot_deg",
    "render_lateral_mm": "render.lateral_mm", "render_depth_frac": "render.depth_frac",
    "render_occluders": "render.occluders", "render_emission": "render.emission",
    "finetune_minutes": "finetune.minutes", "finetune_iterations": "finetune.iterations",
    "finetune_crops_per_instance": "pose.crops_per_instance", "finetune_synth_crops": "finetune.synth_crops",
    "finetune_cad_renders": "finetune.cad_renders", "pseudo_evals": "pseudo.max_evals",
    "pseudo_scale": "pseudo.scale", "depth_calibration": "eval.depth_calibration",
    "depth_calibration_min_images": "eval.calibration_min_images", "overlay_frames": "report.overlay_frames",
}


def config_from_dict(d: dict, where: str = "config", base_dir: str | Path = ".") -> SelfSupConfig:
    """Typed, validated config from a (nested or dotted) mapping; unknown keys, wrong types and keys
    the run sets itself are errors. Relative paths are resolved against ``base_dir``."""
    if isinstance(d, dict):
        old = sorted(k for k in d if k in RENAMED)
        if old:
            raise ConfigError(f"{where}: key(s) of the earlier flat config: "
                              + ", ".join(f"{k} is now {RENAMED[k]}" for k in old))
    base = Path(base_dir).expanduser().resolve()
    return from_dict(SelfSupConfig, d, where, base, RUN_OWNED, PATH_KEYS).validate(where)


def load_config(path: str | Path, overrides: dict | None = None) -> SelfSupConfig:
    """Read a JSON or YAML config (``texpose run CONFIG``), with ``--set`` overrides on top."""
    path = Path(path)
    d = load_mapping(path)
    if overrides and isinstance(d, dict):  # a file that is no mapping: config_from_dict says so
        d = merge(expand_dotted(d, str(path)), overrides)
    return config_from_dict(d, where=str(path), base_dir=path.parent.resolve())
