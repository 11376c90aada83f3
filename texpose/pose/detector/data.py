"""Detector training frames: every image of BOP datasets with ground truth, in memory, sampled with
a random zoom-in and the pose estimator's colour / blur / noise augmentation.

Frames keep their full resolution (uint8) so that a zoomed view is resampled from the original
pixels; boxes are the amodal ``bbox_obj`` of ``scene_gt_info.json``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from tqdm import tqdm

from ...data.bop import BopDataset
from ...data.io import DataError
from .model import draw_targets


@dataclass
class Frame:
    rgb: np.ndarray        # (H, W, 3) uint8
    boxes: np.ndarray      # (N, 4) amodal [x, y, w, h] pixels
    classes: np.ndarray    # (N,) index into the detector's obj_ids
    ignore: np.ndarray     # (N,) bool: too occluded to be a positive (visib_fract < min_visib)


def load_frames(dataset: BopDataset, split: str, obj_ids: list[int], min_visib: float,
                scene_ids: list[int] | None = None, progress: bool = True) -> list[Frame]:
    """Every image of ``split`` (scenes ``scene_ids`` or all) with its instances of ``obj_ids``."""
    index = {o: i for i, o in enumerate(obj_ids)}
    frames = []
    for sid in scene_ids or dataset.scene_ids(split):
        scene = dataset.scene(sid, split)
        if not scene.gt_info:
            raise DataError(f"{scene.path}: no scene_gt_info.json (the detector needs its amodal boxes)")
        for im in tqdm(sorted(scene.gt), desc=f"frames of {split}/{sid:06d}", disable=not progress, leave=False):
            recs = [(g.obj_id, i) for g, i in zip(scene.gt[im], scene.gt_info[im]) if g.obj_id in index]
            frames.append(Frame(scene.rgb(im),
                                np.asarray([i.bbox_obj for _, i in recs], np.float32).reshape(-1, 4),
                                np.asarray([index[o] for o, _ in recs], np.int64),
                                np.asarray([i.visib_fract < min_visib for _, i in recs], bool)))
    if not frames:
        raise DataError(f"{dataset.root}: no {split} images to train the detector on")
    return frames


def zoomed(frame: Frame, size_wh: tuple[int, int], zoom: float, rng: np.random.Generator) \
        -> tuple[np.ndarray, np.ndarray]:
    """A random window of 1/zoom of the frame resized to ``size_wh``: (h, w, 3) uint8 and its boxes."""
    H, W = frame.rgb.shape[:2]
    ww, wh = W / zoom, H / zoom
    x0, y0 = rng.uniform(0, W - ww), rng.uniform(0, H - wh)
    sx, sy = size_wh[0] / ww, size_wh[1] / wh
    A = np.array([[sx, 0, -x0 * sx], [0, sy, -y0 * sy]], np.float32)
    img = cv2.warpAffine(frame.rgb, A, size_wh, flags=cv2.INTER_AREA if zoom < 1.5 else cv2.INTER_LINEAR)
    b = frame.boxes.copy()
    b[:, 0], b[:, 1], b[:, 2], b[:, 3] = (b[:, 0] - x0) * sx, (b[:, 1] - y0) * sy, b[:, 2] * sx, b[:, 3] * sy
    return img, b


def collate(frames: list[Frame], idx: np.ndarray, cfg, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """A training batch: img (B, 3, H, W) in [0, 1] and the stacked targets of :func:`draw_targets`."""
    m = cfg.model
    h, w = m.input_height // m.stride, m.input_width // m.stride
    imgs, heat, ign, cell, size, off = [], [], [], [], [], []
    for b, i in enumerate(idx):
        f = frames[i]
        img, boxes = zoomed(f, (m.input_width, m.input_height), rng.uniform(*cfg.zoom), rng)
        t = draw_targets(boxes, f.classes, f.ignore, m.num_classes, h, w, m.stride)
        imgs.append(img)
        heat.append(t["heat"])
        ign.append(t["ignore"])
        cell.append(t["cell"] + b * h * w)
        size.append(t["size"])
        off.append(t["offset"])
    return {"img": torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0,
            "heat": torch.from_numpy(np.stack(heat)), "ignore": torch.from_numpy(np.stack(ign)),
            "cell": torch.from_numpy(np.concatenate(cell)), "size": torch.from_numpy(np.concatenate(size)),
            "offset": torch.from_numpy(np.concatenate(off))}


__all__ = ["Frame", "load_frames", "zoomed", "collate"]
