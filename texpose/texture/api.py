"""Learn a texture from photos and poses: :func:`learn_texture`, what ``texpose learn-texture`` runs and
``texpose.learn_texture`` is (the Python API, :mod:`texpose.api`)."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import LearnConfig

log = logging.getLogger(__name__)


@dataclass
class LearnTextureInputs:
    """What to learn from: object ``obj_id`` in the photos of one BOP scene, with initial (rough) poses.

    Paths are relative to the current folder. ``poses``: a scene_gt-style JSON (cam_R_m2c, cam_t_m2c in mm)
    or a BOP results CSV (the highest score per image); ``masks``: a folder of visible masks
    ({im:06d}_{k:06d}.png or {im:06d}.png; None: the CAD silhouette at each initial pose); ``images``: image ids
    (None: every image with a pose); ``pretrained``: a pretrain.pt to reuse instead of pretraining;
    ``masks_from_poses``: the given masks were derived from the initial poses and follow refined ones."""

    dataset: str
    scene_id: int
    obj_id: int
    poses: str
    out: str
    split: str = "test"
    masks: str | None = None
    images: list[int] | None = None
    pretrained: str | None = None
    masks_from_poses: bool = False


@dataclass
class LearnTextureResult:
    """What :func:`learn_texture` wrote (absolute paths) and learned."""

    out: Path                       # the output folder
    texture: Path                   # OUT/texture.pt: load with texpose.texture.field.load_texture_field
    pretrain: Path | None           # OUT/pretrain.pt (None: inputs.pretrained was reused)
    comparison_grid: Path           # OUT/comparison_grid.png: real crop | CAD colours | learned texture
    refined_poses: Path | None      # OUT/poses_refined.json (scene_gt layout, mm) with pose refinement on
    im_ids: list[int]               # the training images used
    field: object                   # the learned texpose.texture.field.TextureField (a torch module)


def learn_texture(inputs: LearnTextureInputs, config: LearnConfig | None = None, *, device: str = "cpu",
                  seed: int = 0, threads: int | None = None, resume: bool = True,
                  progress: bool | None = None) -> LearnTextureResult:
    """Geometric pretraining on the CAD model, then the texture field learned from the photos at their
    initial poses (E_rec + E_adv + E_reg; with ``config.train.refine.enabled`` the poses are refined too).

    ``config``: the learner's sizes (default :class:`~texpose.texture.config.LearnConfig`); ``device`` /
    ``seed`` are set on both its stages; ``threads``: torch and OpenCV threads of this process (None: every
    core); ``resume``: continue from the checkpoints in ``inputs.out``; ``progress``: progress bars (None: as
    the config says). Returns the checkpoint's path and the others in a :class:`LearnTextureResult`.
    """
    from ..runinfo import set_threads
    from .data import TextureDataset, read_initial_poses
    from .renders import write_comparison_grid
    from .trainer import TextureTrainer, load_pretrained, pretrain_geometry

    if not isinstance(inputs, LearnTextureInputs):
        raise TypeError(f"learn_texture: inputs must be a LearnTextureInputs, got {type(inputs).__name__}")
    set_threads(threads)
    cfg = (config or LearnConfig()).with_run(device, seed, progress)
    out = Path(inputs.out)
    out.mkdir(parents=True, exist_ok=True)
    poses, index = read_initial_poses(inputs.poses, inputs.obj_id, inputs.scene_id)
    ds = TextureDataset.from_bop(inputs.dataset, inputs.scene_id, inputs.obj_id, poses, split=inputs.split,
                                 masks_dir=inputs.masks, mask_index=index, crop_size=cfg.crop_size,
                                 im_ids=inputs.images, progress=progress is not False)
    if inputs.masks and inputs.masks_from_poses:
        ds.masks_from_poses = True
    log.info("%d training views of object %d", len(ds), inputs.obj_id)
    if inputs.pretrained:
        pre = load_pretrained(inputs.pretrained, device)
    else:
        pre = pretrain_geometry(ds.mesh, cfg.pretrain, out, resume=resume)
    tr = TextureTrainer(pre, ds, cfg.train, out)
    tr.train(resume=resume)
    refined = None
    if tr.refiner is not None:
        from .refined import write_refined_poses

        write_refined_poses(out, tr, inputs.obj_id)
        refined = out.absolute() / "poses_refined.json"
    rng = np.random.default_rng(seed)
    pick = sorted(rng.choice(len(ds), min(4, len(ds)), replace=False))
    write_comparison_grid(out / "comparison_grid.png", tr.field, ds.caster, [ds.views[i] for i in pick])
    log.info("texture written to %s", out / "texture.pt")
    out = out.absolute()
    return LearnTextureResult(out=out, texture=out / "texture.pt",
                              pretrain=None if inputs.pretrained else out / "pretrain.pt",
                              comparison_grid=out / "comparison_grid.png", refined_poses=refined,
                              im_ids=[int(v.im_id) for v in ds.views], field=tr.field)
