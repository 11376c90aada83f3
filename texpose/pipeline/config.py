"""The self-supervision loop's typed config (``texpose selfsup`` flags = ``texpose run`` keys).

Default sizes are chosen so that one loop for one object fits in about an hour on
2 CPU cores (threads=1 per process, measured in benchmarks/selfsup.py):

=====================  ==========  ===================================================
size                   CPU default  larger settings for a GPU (``device: cuda``)
=====================  ==========  ===================================================
synth_crops            3000         20000 ray-cast crops per object
pretrain_renders       1000         5000 Blender renders of the CAD model (its own colours)
input_size / width     64 / 32      128 / 64 (or 256 / 64, GDR-Net's crop)
pretrain_minutes       15           60-120 (or ``pretrain_iterations``)
texture_pretrain_iters 600          50000 (official E_pre)
texture_iters          600          20000-138000 (official duck: ~138k)
texture_crop_size      128          128 (the official crop)
bake_resolution        512          1024
renders (N')           1000         2000 (the official code: 1869 novel views)
render_size            128          256
render_samples         8            32 with ``render_denoise: oidn``
render_occluders       [0, 2]       [0, 2] primitives in front of the object per render
render_emission        [0.5, 1.0]   share of the baked texture shown as unlit radiance, per render
finetune_minutes       10           30-60
finetune_synth_crops   = synth_crops  (the pretraining crops are reused; 0: renders only)
=====================  ==========  ===================================================

Blender renders on the CPU here; on a GPU machine set ``render_device: cuda`` (or optix).

A config file for ``texpose run`` (YAML or JSON; relative paths are relative to the file;
id lists are lists, "3,8,17" strings, or files of ids)::

    dataset: ../shared/data/lmo
    scene_id: 2
    obj_ids: [9]
    train_images: train_ids.txt
    test_images: test_ids.txt
    out: runs/selfsup_duck
    scheme: texpose          # or pseudo, gt
    pretrain_minutes: 15
    renders: 1000
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..data.io import DataError, read_json

SCHEMES = ("texpose", "pseudo", "gt")


class ConfigError(DataError):
    """A self-supervision config is malformed; the message names the file and the key."""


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
    # method
    scheme: str = "texpose"              # texpose | pseudo (pseudo-pose self-training) | gt (upper bound)
    loops: int = 1                       # repeats of stages 2-5, each from the last fine-tuned model
    pose_model: str | None = None        # skip pretraining: a train-pose checkpoint of these objects
    device: str = "cpu"
    threads: int = 1                     # torch / OpenCV / Blender threads
    seed: int = 0
    box_seed: int = 0                    # seed of the jittered GT boxes (same for every method)
    pose_mode: str = "hybrid"            # pnp | head | hybrid (head/hybrid need patch_pnp)
    # (1) pretraining on ray-cast crops and Blender renders of the CAD models
    input_size: int = 64
    width: int = 32
    patch_pnp: bool = True               # the head's translation halves the depth error on LM-O (hybrid)
    synth_crops: int = 3000              # per object
    views: str = "upper"                 # sphere | upper (LineMOD convention)
    depth_mm: tuple[float, float] = (550.0, 1250.0)
    pretrain_renders: int = 1000         # Blender renders per object of the CAD model with its own colours
    pretrain_minutes: float | None = 15.0
    pretrain_iterations: int = 20000     # used when pretrain_minutes is null
    batch_size: int = 32
    # (3) texture learning + bake
    texture_pretrain_iters: int = 600
    texture_iters: int = 600
    texture_crop_size: int = 128
    texture_batch_images: int = 8
    texture_width: int = 128
    use_adv: bool = True
    use_reg: bool = True
    bake_resolution: int | None = 512
    # (4) rendering N' views of the baked model (Blender)
    renders: int = 1000                  # N' per object
    render_size: int = 128               # zoomed crops of render_pad x the projected box
    render_pad: float = 2.0
    render_samples: int = 8
    render_denoise: str = "none"
    render_device: str = "cpu"
    recipe: str = "hdri"                 # hdri | images | room | plain | black
    backgrounds: str | None = None       # folder of photos (recipe 'images', room textures)
    render_rot_deg: float = 10.0         # perturbation of the matched predicted poses
    render_lateral_mm: float = 10.0
    render_depth_frac: float = 0.05
    render_occluders: tuple[int, int] = (0, 2)  # random primitives in front of the object per frame (LM-O occlusion)
    render_emission: tuple[float, float] = (0.5, 1.0)  # share of the baked texture shown unlit (holds real shading)
    # (5) fine-tuning
    finetune_minutes: float | None = 10.0
    finetune_iterations: int = 3000      # used when finetune_minutes is null
    finetune_crops_per_instance: int = 2
    finetune_synth_crops: int | None = None  # ray-cast CAD crops per object mixed in; None: synth_crops (reused), 0: none
    finetune_cad_renders: bool = False   # texpose, gt: also mix in the pretraining Blender renders of the CAD model
    # pseudo scheme: render-and-compare refinement of the predicted poses
    pseudo_evals: int = 150              # silhouette renders per instance
    pseudo_scale: float = 0.5            # image scale of the silhouette comparison
    # (6) evaluation and report
    depth_calibration: bool = True       # also report each model with its label-free depth factor (pose/calibrate.py)
    depth_calibration_min_images: int = 20  # fewer train images with a pose: factor 1 (median SE ~7.5 % / sqrt(n))
    overlay_frames: int = 4
    progress: bool = True

    @property
    def finetune_synth(self) -> int:
        return self.synth_crops if self.finetune_synth_crops is None else self.finetune_synth_crops

    def validate(self, where: str = "config") -> "SelfSupConfig":
        errs = []
        if self.scheme not in SCHEMES:
            errs.append(f"scheme: {self.scheme!r} not in {SCHEMES}")
        if not self.obj_ids:
            errs.append("obj_ids: at least one object is needed")
        if len(set(self.obj_ids)) != len(self.obj_ids):
            errs.append(f"obj_ids: duplicates in {self.obj_ids}")
        if not self.train_images:
            errs.append("train_images: empty")
        if not self.test_images:
            errs.append("test_images: empty")
        overlap = sorted(set(self.train_images) & set(self.test_images))
        if overlap:
            errs.append(f"train_images and test_images overlap: {overlap[:10]}")
        if self.loops < 1:
            errs.append(f"loops: must be >= 1, got {self.loops}")
        if self.threads is not None and self.threads < 1:
            errs.append(f"threads: must be >= 1, got {self.threads}")
        if self.pose_mode not in ("pnp", "head", "hybrid"):
            errs.append(f"pose_mode: {self.pose_mode!r} not in pnp, head, hybrid")
        if self.views not in ("sphere", "upper"):
            errs.append(f"views: {self.views!r} not in sphere, upper")
        if self.input_size % 32:
            errs.append(f"input_size: must be a multiple of 32, got {self.input_size}")
        if self.pose_model is None and self.synth_crops < 1:
            errs.append("synth_crops: must be >= 1 to pretrain (or give pose_model)")
        if self.pretrain_renders < 0:
            errs.append(f"pretrain_renders: must be >= 0, got {self.pretrain_renders}")
        lo, hi = self.render_occluders
        if not 0 <= lo <= hi <= 8:
            errs.append(f"render_occluders: need 0 <= lo <= hi <= 8, got {list(self.render_occluders)}")
        lo, hi = self.render_emission
        if not 0.0 <= lo <= hi <= 1.0:
            errs.append(f"render_emission: need 0 <= lo <= hi <= 1, got {list(self.render_emission)}")
        if self.depth_calibration_min_images < 1:
            errs.append(f"depth_calibration_min_images: must be >= 1, got {self.depth_calibration_min_images}")
        if self.renders < 1 and self.scheme != "pseudo":
            errs.append(f"renders: must be >= 1, got {self.renders}")
        if errs:
            raise ConfigError(f"{where}: invalid self-supervision config:\n  - " + "\n  - ".join(errs))
        return self


_FIELDS = {f.name: f for f in dataclasses.fields(SelfSupConfig)}
_REQUIRED = [n for n, f in _FIELDS.items()
             if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
_HINTS = typing.get_type_hints(SelfSupConfig)


def _coerce(name: str, v: Any, base: Path, where: str) -> Any:
    """Check/convert one value against the field's annotation (clear error naming the key)."""
    from ..eval.cli import parse_id_list

    hint = _HINTS[name]
    is_union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    args = typing.get_args(hint) if is_union else ()
    optional = type(None) in args
    if v is None:
        if optional:
            return None
        raise ConfigError(f"{where}: {name}: may not be null")
    core = [a for a in args if a is not type(None)] if is_union else [hint]
    t = core[0] if len(core) == 1 else hint
    origin = typing.get_origin(t)
    try:
        if origin is list:  # id lists: [1, 5], "1,5" or a file of ids (relative to the config file)
            if isinstance(v, str):
                p = Path(v)
                p = p if p.is_absolute() else base / p
                return parse_id_list(str(p) if p.is_file() else v)
            if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, int) for x in v):
                raise TypeError("expected a list of integer ids")
            return [int(x) for x in v]
        if origin is tuple:
            if not isinstance(v, (list, tuple)) or len(v) != 2:
                raise TypeError("expected a [lo, hi] pair")
            if typing.get_args(t)[0] is int:
                if any(isinstance(x, bool) or not isinstance(x, int) for x in v):
                    raise TypeError("expected a [lo, hi] pair of integers")
                return (int(v[0]), int(v[1]))
            return (float(v[0]), float(v[1]))
        if t is bool:
            if not isinstance(v, bool):
                raise TypeError("expected true or false")
            return v
        if t is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError("expected an integer")
            return v
        if t is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError("expected a number")
            return float(v)
        if t is str:
            if not isinstance(v, str):
                raise TypeError("expected a string")
            return v
    except (TypeError, DataError) as e:
        raise ConfigError(f"{where}: {name}: {e} (got {v!r})") from None
    return v


_PATH_KEYS = ("dataset", "out", "pose_model", "backgrounds")


def config_from_dict(d: dict, where: str = "config", base_dir: str | Path = ".") -> SelfSupConfig:
    """Typed, validated config from a plain mapping; unknown keys and wrong types are errors.
    Relative paths are resolved against ``base_dir`` (the config file's folder)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: a config is a mapping of keys to values, got {type(d).__name__}")
    unknown = sorted(set(d) - set(_FIELDS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_FIELDS)}")
    missing = [k for k in _REQUIRED if k not in d]
    if missing:
        raise ConfigError(f"{where}: missing required key(s) {missing}")
    base = Path(base_dir)
    kw = {k: _coerce(k, v, base, where) for k, v in d.items()}
    for k in _PATH_KEYS:
        if isinstance(kw.get(k), str):
            p = Path(kw[k]).expanduser()
            kw[k] = str(p if p.is_absolute() else (base / p))
    return SelfSupConfig(**kw).validate(where)


def load_config(path: str | Path) -> SelfSupConfig:
    """Read a JSON or YAML config (``texpose run CONFIG``)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            d = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: malformed YAML: {e}") from None
    elif path.suffix.lower() == ".json":
        d = read_json(path)
    else:
        raise ConfigError(f"{path}: a config must be .json, .yaml or .yml")
    return config_from_dict(d, where=str(path), base_dir=path.parent.resolve())
