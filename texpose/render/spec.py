"""Render job specs: typed dataclasses, loaded from JSON/YAML and validated
without Blender (the Kubric idea: the scene is plain data, Blender an adapter).

A job says which objects to render (mesh file or BOP obj_id, material), which
scene recipe (``texpose/render/blender_scenes/<name>.json``), how cameras and poses are chosen,
the resolution (or a zoomed crop), the sampling settings, the seed, the output
folder and the number of shards. Paths in a job file are relative to that file.

Units: millimetres for poses and distances, degrees for angles, pixels for
intrinsics (OpenCV convention, see :mod:`texpose.geometry.conventions`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..config import ConfigError, expand_dotted, from_dict, load_mapping
from ..data.io import DataError

RECIPES = ("black", "plain", "hdri", "images", "room", "physics")
MATERIALS = ("mesh", "vertex", "texture", "pbr")
POSE_SOURCES = ("random", "list", "match", "physics")
DEVICES = ("cpu", "cuda", "optix")
#: the largest image side a job may render (width, height, crop size, each times render.supersample): a
#: larger one does not fit Cycles' and the labels' buffers on any machine (16384^2 RGBA float: 4 GiB a pass)
MAX_IMAGE_SIDE = 16384


class JobError(DataError):
    """A render job is malformed; the message names the file/field and the problem."""


# ---------------------------------------------------------------- parts
@dataclass
class MaterialSpec:
    """How an object looks.

    kind: ``mesh`` (the model's own texture if it has one, else its vertex
    colours, else grey), ``vertex`` (vertex colours, required), ``texture`` (UV
    texture, required), ``pbr`` (random base colour, roughness, metallic per frame).
    roughness / metallic: ranges sampled per frame (all kinds); hue/value jitter
    applies to mesh colours (0 = exact CAD colours). emission: range of the share of
    the surface that shows its colour as radiance, unlit (sampled per frame): a texture
    learned from photos already holds the real shading, and relighting it as an albedo
    darkens it (the bundled HDRIs light a diffuse surface at 0.2-1x).
    """

    kind: str = "mesh"
    roughness: tuple[float, float] = (0.5, 0.5)
    metallic: tuple[float, float] = (0.0, 0.0)
    specular: tuple[float, float] = (0.5, 0.5)
    value_jitter: float = 0.0
    emission: tuple[float, float] = (0.0, 0.0)


@dataclass
class ObjectSpec:
    """One object model: a mesh file (PLY/OBJ/GLB in ``units``) with its BOP obj_id."""

    path: str
    obj_id: int
    material: MaterialSpec = field(default_factory=MaterialSpec)
    units: str = "mm"


@dataclass
class CameraSpec:
    """Intrinsics: a fixed BOP ``cam_K`` (9 row-major values) with width/height,
    or, when ``fx_range`` is given, fx sampled per frame (fy = fx * fy/fx of cam_K)
    and the principal point jittered by +-``c_jitter_px``."""

    cam_K: list[float] = field(default_factory=lambda: [572.4114, 0.0, 325.2611, 0.0, 573.57043,
                                                        242.04899, 0.0, 0.0, 1.0])
    width: int = 640
    height: int = 480
    fx_range: tuple[float, float] | None = None
    c_jitter_px: float = 0.0

    @property
    def K(self) -> np.ndarray:
        return np.asarray(self.cam_K, dtype=np.float64).reshape(3, 3)


@dataclass
class RandomViews:
    """Random views of the target(s): camera on a shell around the first target.

    distance_mm: camera-to-object distance; elevation_deg above the object's xy
    plane; azimuth_deg; inplane_deg: roll about the viewing axis. The object
    centre projects at a random pixel such that its projected box stays in the
    image, except for a fraction up to ``max_truncation`` of the box size.
    Extra targets (``objects_per_frame`` > 1) are placed around the first one
    without intersecting it (bounding spheres ``spacing`` apart).
    """

    distance_mm: tuple[float, float] = (400.0, 1000.0)
    elevation_deg: tuple[float, float] = (5.0, 89.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    inplane_deg: tuple[float, float] = (-30.0, 30.0)
    max_truncation: float = 0.0
    objects_per_frame: int = 1
    spacing: float = 1.05
    scatter_mm: float = 300.0


@dataclass
class PhysicsScenes:
    """Scenes as BOP's PBR training images are made (BlenderProc): objects dropped with rigid-body physics
    onto the floor of a closed room, then seen from ``views_per_scene`` cameras (``pose.random``: distance,
    elevation above the floor, azimuth, roll), each looking at one of the settled targets.

    Per scene: ``targets`` job objects (drawn without repetition) and ``primitives`` distractor primitives
    (``primitive_size_mm``; unlabelled) start at random rotations over a ``drop_area_mm`` square (half side),
    ``drop_height_mm`` above the floor, stacked so that their bounding spheres do not overlap. Blender's
    rigid-body world (Bullet; convex-hull collision shapes, as BlenderProc's default) runs at 24 fps with
    ``substeps`` per frame until nothing has moved more than ``rest_mm`` / ``rest_deg`` over ``check_frames``
    frames, or for ``max_frames``. Bodies outside the room are removed; then the settled poses are checked on the
    meshes themselves: no pair may interpenetrate deeper than ``max_penetration_mm``, and each body must rest on the
    floor or touch another body (within ``contact_mm``). A scene that fails is simulated again from new drops
    (up to ``attempts`` times). The room (floor, 4 walls, ceiling: the recipe's materials and lights) is the
    simulation's: ``room_half_mm`` from the centre to each wall, ``room_height_mm`` high."""

    views_per_scene: int = 10
    targets: tuple[int, int] = (1, 8)
    primitives: tuple[int, int] = (2, 6)
    primitive_size_mm: tuple[float, float] = (30.0, 120.0)
    drop_area_mm: float = 200.0
    drop_height_mm: tuple[float, float] = (60.0, 400.0)
    room_half_mm: float = 1600.0
    room_height_mm: float = 2000.0
    substeps: int = 10
    solver_iterations: int = 20
    max_frames: int = 240
    check_frames: int = 24
    rest_mm: float = 0.5
    rest_deg: float = 0.5
    friction: float = 0.6
    restitution: float = 0.1
    max_penetration_mm: float = 1.0
    contact_mm: float = 2.0
    attempts: int = 3


@dataclass
class PoseSource:
    """Where poses come from.

    kind ``random``: :class:`RandomViews`. ``physics``: :class:`PhysicsScenes` (with the ``physics`` recipe;
    the cameras from ``random``). ``list``: every image of a BOP scene
    (``scene_gt`` + ``scene_camera`` files; ``scene_gt`` may also be a BOP results
    CSV of one scene, e.g. an estimator's predictions; each image's cam_K is used and the
    resolution from ``camera``). ``match``: each frame draws one image of that list
    at random and perturbs every pose (``rot_deg``, ``lateral_mm``, ``depth_frac``:
    :func:`texpose.geometry.rotations.perturb_pose`), e.g. to match the pose
    distribution of an estimator's predictions on real images.
    """

    kind: str = "random"
    random: RandomViews = field(default_factory=RandomViews)
    physics: PhysicsScenes = field(default_factory=PhysicsScenes)
    scene_gt: str | None = None
    scene_camera: str | None = None
    im_ids: list[int] | None = None
    rot_deg: float = 10.0
    lateral_mm: float = 10.0
    depth_frac: float = 0.05


@dataclass
class CropSpec:
    """Render directly a square zoom-in crop around a target (intrinsics adjusted
    exactly: K_crop = A @ cam_K, see :class:`texpose.geometry.camera.ZoomCrop`).

    The crop side is ``pad_scale`` x max(w, h) of the target's projected box,
    with random scale jitter (x [1 - scale_jitter, 1 + scale_jitter]) and centre
    shift (+-shift_jitter x box size), as GDR-Net's dynamic zoom-in.
    """

    enabled: bool = False
    size: int = 128
    pad_scale: float = 1.5
    scale_jitter: float = 0.0
    shift_jitter: float = 0.0
    target: int = 0


@dataclass
class RecipeSpec:
    """Scene recipe by name (``texpose/render/blender_scenes/<name>.json``) with overrides.

    hdri: extra .exr/.hdr environment files (the 8 HDRIs shipped with bpy are
    always available to ``hdri``/``images``/``room`` unless ``bundled_hdri`` is
    false); images: folder of background photos (``images`` recipe; also used as
    room textures when given); params: overrides of the recipe's JSON values.
    """

    name: str = "black"
    hdri: list[str] = field(default_factory=list)
    bundled_hdri: bool = True
    images: str | None = None
    params: dict[str, Any] = field(default_factory=dict)


DENOISERS = ("none", "oidn", "cycles")
DENOISE_QUALITIES = ("fast", "balanced", "high")
# ``--quality`` / ``render.quality``: named Cycles settings, measured against a converged reference of the
# same frames (benchmarks/render.py --quality, 640 x 480, 2 cores, PSNR inside the object masks / over the
# frame): fast 21.8 / 33.4 dB (visible grain and fireflies), clean 29.5 / 40.7 dB (plain recipe's composited
# background, 128 px crops: 37.6 / 43.3), high 32 spp + the balanced denoiser. ``fast`` is RenderSettings' defaults
# until the pose measurement of issue 27 decides.
QUALITY_PRESETS: dict[str, dict[str, Any]] = {
    "fast": {"samples": 8, "adaptive_threshold": 0.05, "denoise": "none"},
    "clean": {"samples": 8, "adaptive_threshold": 0.05, "denoise": "oidn", "denoise_quality": "fast"},
    "high": {"samples": 32, "adaptive_threshold": 0.01, "denoise": "oidn", "denoise_quality": "balanced"},
}


def quality_settings(name: str, where: str = "render.quality") -> dict[str, Any]:
    """The RenderSettings values of a named quality preset."""
    if name not in QUALITY_PRESETS:
        raise JobError(f"{where}: {name!r} not in {tuple(QUALITY_PRESETS)}")
    return dict(QUALITY_PRESETS[name])


@dataclass
class RenderSettings:
    """Cycles settings.

    samples / adaptive_threshold (0 = off) / adaptive_min_samples (before a pixel may stop; 0: Cycles'
    automatic value, which at a 0.05 threshold exceeds 32 samples, so that few-sample renders never stop
    early); denoise: ``none``, ``oidn`` (one persistent Open Image Denoise filter per worker on the beauty
    pass, guided by Cycles' albedo and normal passes; quality ``denoise_quality``: fast / balanced / high;
    ``denoise_world``: pixels that hit nothing are exact with point-sampled colour: ``keep`` leaves them
    out of the filter, which sees the surfaces continued over them; ``filter``: the whole image through the
    filter; ``auto``: keep where the film is transparent (the background is composited after the filter,
    which would blend the film's black into the silhouettes), filter where the world is seen, a background
    like any other to the filter) or ``cycles`` (Cycles' own OIDN, set up per frame: the BlenderProc way,
    for comparisons); clamp_indirect (Cycles' indirect sample clamp, 0 = off) and filter_glossy (its blur
    of glossy paths) remove fireflies; light_tree: Cycles' light tree; max_bounces; supersample: odd
    factor s: the image is rendered at s x the resolution with pixel-centre samples, labels are read at
    the centre sub-pixel (exact) and RGB is box-filtered (anti-aliased); threads 0 = all cores;
    rgb_format png/jpg; label_render: ``same`` (labels from the passes of the
    colour render) or ``separate`` (a second 1-sample render for the labels, the
    BlenderProc way, only for comparisons); filter_width: pixel filter of the
    colour render (labels need ~0: with ``same`` it is forced to 0.01 px);
    depth_scale: mm per unit of the uint16 depth PNG;
    depth_exr: also write float depth (mm) EXR; coords: write xyz/NOCS/normal EXR.
    """

    # fields added after renders were cached, at the values that render as before (runinfo.config_key)
    KEY_SINCE: ClassVar[dict[str, Any]] = {"denoise_quality": "fast", "clamp_indirect": 10.0, "filter_glossy": 1.0,
                                           "light_tree": False, "denoise_world": "filter", "adaptive_min_samples": 0}

    samples: int = 8
    adaptive_threshold: float = 0.05
    adaptive_min_samples: int = 0
    denoise: str = "none"
    denoise_quality: str = "fast"
    denoise_world: str = "auto"
    clamp_indirect: float = 10.0
    filter_glossy: float = 1.0
    light_tree: bool = False
    max_bounces: int = 3
    supersample: int = 1
    device: str = "cpu"
    threads: int = 0
    rgb_format: str = "png"
    jpeg_quality: int = 95
    depth_scale: float = 0.1
    depth_exr: bool = False
    coords: bool = True
    persistent_data: bool = True
    label_render: str = "same"
    filter_width: float = 0.01

    def key_ignored(self) -> set[str]:
        """Fields without effect on the images given the others (left out of cache keys)."""
        return set() if self.denoise == "oidn" else {"denoise_world"}


@dataclass
class JobSpec:
    """A complete render job (see the module docstring)."""

    objects: list[ObjectSpec]
    out_dir: str
    num_frames: int = 10
    seed: int = 0
    shards: int = 1
    workers: int = 1
    split: str = "train_pbr"
    pose: PoseSource = field(default_factory=PoseSource)
    camera: CameraSpec = field(default_factory=CameraSpec)
    crop: CropSpec = field(default_factory=CropSpec)
    recipe: RecipeSpec = field(default_factory=RecipeSpec)
    render: RenderSettings = field(default_factory=RenderSettings)
    base_dir: str = "."

    # -------------------------------------------------------------- helpers
    def resolve(self, p: str | None) -> Path | None:
        """A path of the job, relative to the job file's folder."""
        if p is None:
            return None
        q = Path(p).expanduser()
        return q if q.is_absolute() else Path(self.base_dir) / q

    @property
    def out_path(self) -> Path:
        return self.resolve(self.out_dir)

    def validate(self, check_files: bool = True) -> "JobSpec":
        """Raise :class:`JobError` on any inconsistency; returns self. Every count, size and range is
        checked (NaN fails every check): ranges lo <= hi, lengths, distances and focal lengths > 0,
        images at most :data:`MAX_IMAGE_SIDE` px a side."""
        err = _Errors("job")
        if not self.objects:
            err.add("objects: at least one object is needed")
        ids = [o.obj_id for o in self.objects]
        if len(set(ids)) != len(ids):
            err.add(f"objects: obj_id values must be unique, got {ids}")
        for i, o in enumerate(self.objects):
            if not o.obj_id >= 1:
                err.add(f"objects[{i}].obj_id: must be >= 1 (a BOP object id), got {o.obj_id}")
            if o.material.kind not in MATERIALS:
                err.add(f"objects[{i}].material.kind: {o.material.kind!r} not in {MATERIALS}")
            for name in ("roughness", "metallic", "specular", "emission"):
                lo, hi = getattr(o.material, name)
                if not 0.0 <= lo <= hi <= 1.0:
                    err.add(f"objects[{i}].material.{name}: need 0 <= lo <= hi <= 1, got {(lo, hi)}")
            err.at_least(f"objects[{i}].material.value_jitter", o.material.value_jitter, 0)
            if o.units not in ("mm", "cm", "dm", "m"):
                err.add(f"objects[{i}].units: {o.units!r} not in mm, cm, dm, m")
            if check_files and not self.resolve(o.path).is_file():
                err.add(f"objects[{i}].path: {self.resolve(o.path)} not found")
        err.at_least("num_frames", self.num_frames, 0)
        if not 0 <= self.seed < 2 ** 63:
            err.add(f"seed: must be in 0 .. 2^63 - 1, got {self.seed}")
        if self.shards < 1 or self.workers < 1:
            err.add(f"shards and workers must be >= 1, got {self.shards}, {self.workers}")
        self._validate_pose(err, check_files)
        self._validate_camera(err)
        rc = self.recipe
        if rc.name not in RECIPES and not str(rc.name).endswith(".json"):
            err.add(f"recipe.name: {rc.name!r} not in {RECIPES} (or a path to a recipe .json)")
        if rc.name == "images" and rc.images is None:
            err.add("recipe.images: the 'images' recipe needs a folder of background photos")
        if check_files and rc.images is not None and not self.resolve(rc.images).is_dir():
            err.add(f"recipe.images: {self.resolve(rc.images)} is not a folder")
        for i, h in enumerate(rc.hdri):
            if Path(h).suffix.lower() not in (".exr", ".hdr"):
                err.add(f"recipe.hdri[{i}]: {h} is not an .exr/.hdr file")
            elif check_files and not self.resolve(h).is_file():
                err.add(f"recipe.hdri[{i}]: {self.resolve(h)} not found")
        self._validate_render(err)
        err.raise_if_any()
        return self

    def _validate_pose(self, err: "_Errors", check_files: bool) -> None:
        p = self.pose
        if p.kind not in POSE_SOURCES:
            err.add(f"pose.kind: {p.kind!r} not in {POSE_SOURCES}")
        if p.kind in ("list", "match"):
            for name in ("scene_gt", "scene_camera"):
                f = getattr(p, name)
                if f is None:
                    err.add(f"pose.{name}: required for pose.kind={p.kind!r}")
                elif check_files and not self.resolve(f).is_file():
                    err.add(f"pose.{name}: {self.resolve(f)} not found")
        if p.im_ids is not None and p.kind != "random":
            if not p.im_ids and (p.kind == "list" or self.num_frames > 0):  # no frame, or none to match
                err.add("pose.im_ids: empty (null: every image of pose.scene_gt)")
            elif p.im_ids and min(p.im_ids) < 0:
                err.add(f"pose.im_ids: image ids must be >= 0, got {min(p.im_ids)}")
        err.at_least("pose.rot_deg", p.rot_deg, 0)
        err.at_least("pose.lateral_mm", p.lateral_mm, 0)
        if not 0.0 <= p.depth_frac < 1.0:
            err.add(f"pose.depth_frac: must be in [0, 1), got {p.depth_frac}")
        r = p.random
        for name in ("distance_mm", "elevation_deg", "azimuth_deg", "inplane_deg"):
            err.range(f"pose.random.{name}", getattr(r, name))
        if not r.distance_mm[0] > 0:
            err.add(f"pose.random.distance_mm: must be > 0, got {tuple(r.distance_mm)}")
        if not (-90.0 <= r.elevation_deg[0] and r.elevation_deg[1] <= 90.0):
            err.add(f"pose.random.elevation_deg: must be within [-90, 90], got {tuple(r.elevation_deg)}")
        if not 0.0 <= r.max_truncation < 1.0:
            err.add(f"pose.random.max_truncation: must be in [0, 1), got {r.max_truncation}")
        err.at_least("pose.random.objects_per_frame", r.objects_per_frame, 1)
        err.positive("pose.random.spacing", r.spacing)
        err.at_least("pose.random.scatter_mm", r.scatter_mm, 0)
        self._validate_physics(err)

    def _validate_physics(self, err: "_Errors") -> None:
        p, ph = self.pose, self.pose.physics
        base = recipe_base(self)
        if (p.kind == "physics") != (base == "physics"):
            err.add(f"pose.kind {p.kind!r} with recipe {self.recipe.name!r}: physics poses need the physics "
                    f"recipe (its room is the simulation's floor and walls) and the physics recipe needs them")
        if p.kind != "physics":
            return
        err.at_least("pose.physics.views_per_scene", ph.views_per_scene, 1)
        for name in ("targets", "primitives", "primitive_size_mm", "drop_height_mm"):
            err.range(f"pose.physics.{name}", getattr(ph, name))
        if not ph.targets[0] >= 1:
            err.add(f"pose.physics.targets: at least one target a scene, got {tuple(ph.targets)}")
        if not (0 <= ph.primitives[0] and ph.primitives[1] <= 16):  # the Blender scene's pool of primitives
            err.add(f"pose.physics.primitives: must be within 0 .. 16, got {tuple(ph.primitives)}")
        if not ph.primitive_size_mm[0] > 0 or not ph.drop_height_mm[0] >= 0:
            err.add("pose.physics.primitive_size_mm must be > 0 and drop_height_mm >= 0")
        for name in ("drop_area_mm", "room_half_mm", "room_height_mm", "rest_mm", "rest_deg",
                     "max_penetration_mm", "contact_mm"):
            err.positive(f"pose.physics.{name}", getattr(ph, name))
        if ph.room_half_mm <= ph.drop_area_mm:
            err.add(f"pose.physics.room_half_mm ({ph.room_half_mm}) must exceed drop_area_mm ({ph.drop_area_mm})")
        for name in ("substeps", "solver_iterations", "max_frames", "check_frames", "attempts"):
            err.at_least(f"pose.physics.{name}", getattr(ph, name), 1)
        if not (0 <= ph.friction and 0 <= ph.restitution <= 1):
            err.add(f"pose.physics: friction >= 0 and restitution in [0, 1], got {ph.friction}, {ph.restitution}")
        if self.pose.random.distance_mm[1] >= min(ph.room_half_mm, ph.room_height_mm):
            err.add(f"pose.random.distance_mm: up to {self.pose.random.distance_mm[1]} mm does not fit in the "
                    f"room (pose.physics.room_half_mm {ph.room_half_mm}, room_height_mm {ph.room_height_mm})")

    def _validate_camera(self, err: "_Errors") -> None:
        c = self.camera
        if len(c.cam_K) != 9:
            err.add(f"camera.cam_K: needs 9 values, got {len(c.cam_K)}")
        elif not np.isfinite(np.asarray(c.cam_K, dtype=np.float64)).all():
            err.add(f"camera.cam_K: values must be finite, got {list(c.cam_K)}")
        elif abs(c.cam_K[1]) > 1e-9 or not (c.cam_K[0] > 0 and c.cam_K[4] > 0):
            err.add("camera.cam_K: needs fx, fy > 0 and no skew")
        ss = self.render.supersample if self.render.supersample >= 1 else 1
        if c.width < 1 or c.height < 1:
            err.add(f"camera: width/height must be positive, got {c.width}x{c.height}")
        elif c.width > MAX_IMAGE_SIDE or c.height > MAX_IMAGE_SIDE:
            err.add(f"camera: width/height must be <= {MAX_IMAGE_SIDE} px, got {c.width}x{c.height}")
        elif not self.crop.enabled and max(c.width, c.height) * ss > MAX_IMAGE_SIDE:
            err.add(f"camera: {c.width}x{c.height} at render.supersample {ss} renders "
                    f"{c.width * ss}x{c.height * ss} px, more than {MAX_IMAGE_SIDE} a side")
        if c.fx_range is not None:
            err.range("camera.fx_range", c.fx_range)
            if not c.fx_range[0] > 0:
                err.add(f"camera.fx_range: focal lengths must be > 0 px, got {tuple(c.fx_range)}")
        err.at_least("camera.c_jitter_px", c.c_jitter_px, 0)
        cs = self.crop
        if cs.enabled:
            if cs.size < 4:
                err.add(f"crop.size: must be >= 4, got {cs.size}")
            elif cs.size > MAX_IMAGE_SIDE:
                err.add(f"crop.size: must be <= {MAX_IMAGE_SIDE} px, got {cs.size}")
            elif cs.size * ss > MAX_IMAGE_SIDE:
                err.add(f"crop.size: {cs.size} at render.supersample {ss} renders {cs.size * ss} px, more than "
                        f"{MAX_IMAGE_SIDE} a side")
        err.positive("crop.pad_scale", cs.pad_scale)
        if not 0.0 <= cs.scale_jitter < 1.0:
            err.add(f"crop.scale_jitter: must be in [0, 1), got {cs.scale_jitter}")
        err.at_least("crop.shift_jitter", cs.shift_jitter, 0)
        err.at_least("crop.target", cs.target, 0)

    def _validate_render(self, err: "_Errors") -> None:
        s = self.render
        err.at_least("render.samples", s.samples, 1)
        err.at_least("render.adaptive_threshold", s.adaptive_threshold, 0)
        err.at_least("render.adaptive_min_samples", s.adaptive_min_samples, 0)
        if s.denoise not in DENOISERS:
            err.add(f"render.denoise: {s.denoise!r} not in {DENOISERS}")
        if s.denoise_quality not in DENOISE_QUALITIES:
            err.add(f"render.denoise_quality: {s.denoise_quality!r} not in {DENOISE_QUALITIES}")
        if s.denoise_world not in ("auto", "keep", "filter"):
            err.add(f"render.denoise_world: {s.denoise_world!r} not in ('auto', 'keep', 'filter')")
        if not (s.clamp_indirect >= 0 and s.filter_glossy >= 0):
            err.add(f"render.clamp_indirect / filter_glossy: must be >= 0, got {s.clamp_indirect} / {s.filter_glossy}")
        err.at_least("render.max_bounces", s.max_bounces, 0)
        if s.supersample < 1 or s.supersample % 2 == 0:
            err.add(f"render.supersample: must be an odd factor >= 1, got {s.supersample}")
        if s.device not in DEVICES:
            err.add(f"render.device: {s.device!r} not in {DEVICES}")
        err.at_least("render.threads", s.threads, 0)
        if s.rgb_format not in ("png", "jpg"):
            err.add(f"render.rgb_format: {s.rgb_format!r} not in ('png', 'jpg')")
        if not 0 <= s.jpeg_quality <= 100:
            err.add(f"render.jpeg_quality: must be 0 .. 100, got {s.jpeg_quality}")
        if s.label_render not in ("same", "separate"):
            err.add(f"render.label_render: {s.label_render!r} not in ('same', 'separate')")
        err.positive("render.depth_scale", s.depth_scale)
        err.at_least("render.filter_width", s.filter_width, 0)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return d


def recipe_base(job: JobSpec) -> str:
    """The built-in recipe a job's recipe is: its name, or for a custom .json the ``base`` it names (the name
    itself when the file cannot be read: the job's validation and the recipe loader report that)."""
    import json

    name = job.recipe.name
    if not name.endswith(".json"):
        return name
    try:
        return str(json.loads(job.resolve(name).read_text()).get("base", name))
    except (OSError, ValueError, AttributeError):
        return name


class _Errors:
    def __init__(self, where: str):
        self.where, self.items = where, []

    def add(self, msg: str) -> None:
        self.items.append(msg)

    def at_least(self, name: str, v, lo) -> None:
        """``v`` >= ``lo`` (NaN is not)."""
        if not v >= lo:
            self.add(f"{name}: must be >= {lo}, got {v}")

    def positive(self, name: str, v) -> None:
        if not v > 0:
            self.add(f"{name}: must be > 0, got {v}")

    def range(self, name: str, r) -> None:
        """A (lo, hi) range: two finite numbers, lo <= hi."""
        lo, hi = r
        if not (np.isfinite(lo) and np.isfinite(hi)):
            self.add(f"{name}: lo and hi must be finite numbers, got {tuple(r)}")
        elif not lo <= hi:
            self.add(f"{name}: lo > hi in {tuple(r)}")

    def raise_if_any(self) -> None:
        if self.items:
            e = JobError(f"{self.where}: invalid render job:\n  - " + "\n  - ".join(self.items))
            e.problems = list(self.items)  # for a one-line message (texpose render)
            raise e


# ---------------------------------------------------------------- parsing
def job_from_dict(d: dict, base_dir: str | Path = ".", where: str = "job") -> JobSpec:
    """Typed job from a plain (nested or dotted) mapping: unknown keys and wrong types are errors
    (:func:`texpose.config.from_dict`); the values are checked by :meth:`JobSpec.validate`."""
    if not isinstance(d, dict):
        raise JobError(f"{where}: a job is a mapping, got {type(d).__name__}")
    for req in ("objects", "out_dir"):
        if req not in d:
            raise JobError(f"{where}: missing required key {req!r}")
    try:
        d = expand_dotted(dict(d), where)
        d.setdefault("base_dir", str(base_dir))
        r = d.get("render")
        if isinstance(r, dict) and "quality" in r:  # a preset; keys given next to it win
            r = dict(r)
            d["render"] = {**quality_settings(str(r.pop("quality")), f"{where}: render.quality"), **r}
        return from_dict(JobSpec, d, where)
    except ConfigError as e:
        raise JobError(str(e)) from None


def load_job(path: str | Path, validate: bool = True) -> JobSpec:
    """Read a job from JSON or YAML; relative paths are resolved against its folder."""
    path = Path(path)
    try:
        d = load_mapping(path, "job")
    except ConfigError as e:
        raise JobError(str(e)) from None
    if isinstance(d, dict) and "base_dir" in d:
        base = Path(d["base_dir"])
        d["base_dir"] = str(base if base.is_absolute() else path.parent.resolve() / base)
    job = job_from_dict(d, base_dir=path.parent.resolve(), where=str(path))
    if validate:
        try:
            job.validate()
        except JobError as e:
            raise JobError(f"{path}: {e}") from None
    return job


def save_job(job: JobSpec, path: str | Path) -> None:
    """Write the job as JSON (atomic); base_dir is made absolute so the file is portable."""
    from ..data.io import write_json

    d = job.to_dict()
    d["base_dir"] = str(Path(job.base_dir).resolve())
    write_json(path, d)
