"""The pose estimator f_theta: a GDR-Net-style network trained from scratch on a CPU.

Zoomed square crops around 2D boxes (dynamic zoom-in in training) -> a residual
encoder-decoder predicting the visible mask and dense NOCS model coordinates at half
the crop resolution -> RANSAC-EPnP (+ LM refinement) on the masked correspondences.
An optional Patch-PnP head (allocentric 6D rotation + SITE translation) and the
hybrid (R from PnP, t from the head) exist, but PnP on the dense maps is the default:
in FACTS' controlled CPU experiment it gave the best accuracy per CPU-minute in
short budgets, and an end-to-end head wrecked the maps early.

Modules: config (typed configs), crops (crop geometry, exact labels, symmetries),
synth (ray-cast training crops), bop_source (crops of BOP datasets with GT), bank
(in-memory crop arrays), augment, model, pnp, train, predict, calibrate (label-free
depth factor from boxes on unlabelled images), run (high-level training from datasets), cli (`texpose train-pose`, `texpose predict`).
Imports are lazy so that `texpose --help` does not load torch.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "PoseModelConfig": "config", "PoseTrainConfig": "config", "AugmentConfig": "config",
    "fine_tune_config": "config", "PoseNet": "model", "PoseTrainer": "train", "load_checkpoint": "train",
    "PosePredictor": "predict", "predict_dataset": "predict", "read_detections": "predict",
    "gt_detections": "predict", "read_mask_index": "predict", "Detection": "predict",
    "SynthConfig": "synth", "synth_crops": "synth", "bop_crops": "bop_source", "CropBank": "bank",
    "ObjectModel": "objects", "pose_from_maps": "pnp", "PnPConfig": "pnp", "train_pose": "run",
    "DepthCalibration": "calibrate", "fit_depth_calibration": "calibrate", "estimates_with_boxes": "predict",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
