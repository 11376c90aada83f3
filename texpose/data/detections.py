"""2D detections in the BOP / COCO results format: a JSON list of {scene_id, image_id (or im_id),
category_id (or obj_id), bbox [x, y, w, h] in pixels, score, time}."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

from .io import DataError, read_json, write_json

log = logging.getLogger(__name__)


@dataclass
class Detection:
    scene_id: int
    im_id: int
    obj_id: int
    bbox: list[float]          # [x, y, w, h] pixels
    score: float = 1.0
    time: float = -1.0         # seconds of the detector on its image (-1: unknown)

    def to_json(self) -> dict:
        return {"scene_id": self.scene_id, "image_id": self.im_id, "category_id": self.obj_id,
                "bbox": [round(float(v), 2) for v in self.bbox], "score": round(float(self.score), 5),
                "time": round(float(self.time), 4)}


def read_detections(path: str | Path) -> list[Detection]:
    """Detections JSON -> Detection list (clear errors naming the entry; a warning when empty)."""
    path = Path(path)
    recs = read_json(path)
    if isinstance(recs, dict) and "annotations" in recs:  # COCO results wrapped in a dict
        recs = recs["annotations"]
    if not isinstance(recs, list):
        raise DataError(f"{path}: expected a JSON list of detections")
    out = []
    for i, r in enumerate(recs):
        try:
            im = r["image_id"] if "image_id" in r else r["im_id"]
            obj = r["category_id"] if "category_id" in r else r["obj_id"]
            bbox = [float(x) for x in r["bbox"]]
            score = float(r.get("score", 1.0))
            if len(bbox) != 4:
                raise ValueError("bbox needs 4 values [x, y, w, h]")
            # as the results reader: NaN passes every comparison below and then scores as a miss
            if not (math.isfinite(score) and all(math.isfinite(x) for x in bbox)):
                raise ValueError(f"NaN or infinite value in bbox {bbox} or score {score}")
            if bbox[2] <= 0 or bbox[3] <= 0:
                raise ValueError(f"bbox {bbox} has no area")
            out.append(Detection(int(r.get("scene_id", 0)), int(im), int(obj), bbox, score,
                                 float(r.get("time", -1.0))))
        except (KeyError, TypeError, ValueError) as e:
            raise DataError(f"{path}: detection {i}: {e}") from None
    if not out:
        log.warning("%s: no detections in the file: every object counts as not found", path)
    return out


def write_detections(path: str | Path, dets: list[Detection]) -> Path:
    write_json(path, [d.to_json() for d in dets])
    return Path(path)


__all__ = ["Detection", "read_detections", "write_detections"]
