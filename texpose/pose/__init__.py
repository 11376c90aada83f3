"""The pose estimator f_theta: a GDR-Net-style network, one model for a dataset's objects.

Zoomed square crops around 2D boxes (dynamic zoom-in in training) -> an encoder-decoder
(a from-scratch ResNet or the ImageNet-pretrained EfficientNet-Lite0) predicting per object
the visible mask and dense NOCS model coordinates at half the crop resolution ->
RANSAC-EPnP (+ LM refinement) on the masked correspondences for the rotation, and the
Patch-PnP head (allocentric 6D rotation + SITE translation) for the translation (the
"hybrid" pose, the default of models trained with the head: it halves the depth error).

Modules: config (typed configs, the recommended recipes), crops (crop geometry, exact
labels, symmetries), synth (ray-cast training crops), scenes (Blender scene renders of the
objects together, cached), bop_source (crops of BOP datasets with GT), bank (in-memory crop
arrays), augment, backbones, model, pnp, train (trainer, checkpoints, restricting a model to
some of its objects), predict, calibrate (label-free depth factor from boxes on unlabelled
images), run (high-level training from datasets), cli (`texpose train-pose`, `texpose predict`).
Imports are lazy so that `texpose --help` does not load torch.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "PoseModelConfig": "config", "PoseTrainConfig": "config", "AugmentConfig": "config",
    "fine_tune_config": "config", "pose_recipe": "config", "select_objects": "train",
    "SceneRenderConfig": "scenes", "render_scenes": "scenes", "PoseNet": "model", "PoseTrainer": "train", "load_checkpoint": "train",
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
