"""What `texpose train-detector` and the loop call: scene renders (cached) and/or a BOP dataset with
ground truth -> a trained detector."""
from __future__ import annotations

from pathlib import Path

from ...data.bop import BopDataset
from ...data.io import DataError
from ...runinfo import check_device
from ..scenes import render_scenes
from .config import DetectorTrainConfig
from .data import load_frames
from .train import DetectorTrainer


def train_detector(cfg: DetectorTrainConfig, dataset: str | Path, out_dir: str | Path,
                   train_dataset: str | Path | None = None, train_split: str = "train_pbr",
                   train_scenes: list[int] | None = None, resume: bool = True, progress: bool = True) -> Path:
    """Train on ``cfg.scenes.frames`` Blender scene renders of ``dataset``'s CAD models (by default every
    model is shown, those not in ``cfg.obj_ids`` as distractors; the renders are cached by their job,
    :func:`texpose.pose.scenes.render_scenes`, and shared with train-pose) and every image of
    ``train_dataset``'s split. No real image of ``dataset`` is read. Returns OUT/checkpoint.pt."""
    check_device(cfg.device)  # before minutes of rendering
    ds = BopDataset(dataset)
    frames = []
    if cfg.scenes.frames > 0:
        root = render_scenes(ds, list(cfg.obj_ids), cfg.scenes, cfg.depth_mm, cfg.seed, out_dir, cfg.threads,
                             progress)
        frames += load_frames(BopDataset(root), "train_pbr", list(cfg.obj_ids), cfg.min_visib, progress=progress)
    if train_dataset is not None:
        frames += load_frames(BopDataset(train_dataset), train_split, list(cfg.obj_ids), cfg.min_visib,
                              train_scenes, progress)
    if not frames:
        raise DataError("no detector training data: scene frames 0 and no --train-dataset")
    return DetectorTrainer(cfg, frames, out_dir, resume=resume, progress=progress).train()


__all__ = ["train_detector"]
