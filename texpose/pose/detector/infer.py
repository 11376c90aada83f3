"""Detection on full images: the BOP / COCO detections that ``texpose predict --detections`` reads."""
from __future__ import annotations

import logging
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from ...data.bop import BopDataset
from ...data.detections import Detection
from ...data.io import DataError
from .config import DetectConfig
from .model import decode
from .train import detector_from_checkpoint, load_detector

log = logging.getLogger(__name__)


class Detector:
    """A trained detector: ``detect(rgb)`` -> (obj_id, [x, y, w, h], score) of one image."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu", cfg: DetectConfig | None = None):
        ck = load_detector(checkpoint, device)
        self.model = detector_from_checkpoint(ck, device)
        self.obj_ids = list(ck["obj_ids"])
        self.cfg, self.device, self.checkpoint = cfg or DetectConfig(), device, str(checkpoint)

    @torch.no_grad()
    def detect(self, rgb: np.ndarray) -> list[tuple[int, list[float], float]]:
        """(H, W, 3) uint8 -> detections in that image's pixels, best first per object."""
        m = self.model.cfg
        H, W = rgb.shape[:2]
        img = cv2.resize(rgb, (m.input_width, m.input_height), interpolation=cv2.INTER_AREA)
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float().div(255.0).to(self.device)
        out = decode(self.model(x), self.cfg, m.stride, (W / m.input_width, H / m.input_height))[0]
        return [(self.obj_ids[c], box, score) for c, box, score in out]


def detect_dataset(detector: Detector, dataset: BopDataset, scene_ids: list[int], split: str = "test",
                   im_ids: list[int] | None = None, obj_ids: list[int] | None = None,
                   progress: bool = True) -> list[Detection]:
    """Detections of every image (or ``im_ids``) of the scenes (of ``obj_ids``, default all the detector
    knows). Images must have the size of the dataset's camera.json (the detector's training frames)."""
    unknown = sorted(set(obj_ids or []) - set(detector.obj_ids))
    if unknown:
        raise DataError(f"{detector.checkpoint}: the detector knows objects {detector.obj_ids}, not {unknown}")
    cam = dataset.camera
    out = []
    for sid in scene_ids:
        scene = dataset.scene(sid, split)
        for im in tqdm(im_ids if im_ids is not None else scene.image_ids, desc=f"detect scene {sid}",
                       disable=not progress, leave=False):
            rgb = scene.rgb(im)
            if cam is not None and cam.width and (rgb.shape[1], rgb.shape[0]) != (cam.width, cam.height):
                raise DataError(f"{scene.rgb_path(im)}: {rgb.shape[1]} x {rgb.shape[0]} pixels, the dataset's "
                                f"camera.json says {cam.width} x {cam.height}")
            t0 = time.perf_counter()
            dets = [d for d in detector.detect(rgb) if obj_ids is None or d[0] in obj_ids]
            dt = time.perf_counter() - t0
            if not dets:
                log.warning("scene %d image %d (%s): no detection", sid, im, scene.rgb_path(im))
            out += [Detection(sid, im, o, box, s, dt) for o, box, s in dets]
    return out


__all__ = ["Detector", "detect_dataset"]
