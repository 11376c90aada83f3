"""Label-free depth calibration on unlabelled real images.

The estimator's translation is biased on real photos by a few % per object (the
predicted depth; the renders it was trained on show none). Ground truth is not
needed to measure that bias: the 2D amodal box of each detection, the same input
the crop is cut from, should match the box of the model projected at the predicted
pose. Per image the ratio of the two (the square root of their areas' ratio) is
noisy, since the boxes are jittered, the detector's or the benchmark's, and a
wrong rotation changes the projected box too; the median over many unlabelled
images is the depth factor. Scaling t_m2c by it moves the object along its ray:
the rotation and the projected centre stay the same.

The projected box depends on the predicted rotation too, so the factor is only as good as
the rotations: on LM-O the images with a rotation error over 20 deg biased it by up to 7 %
(the cat, README), where those under 20 deg were within 1 %.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..data.io import DataError, read_json, write_json
from ..data.results import PoseEstimate
from ..geometry.camera import project_model

log = logging.getLogger(__name__)


def box_depth_ratio(T_m2c: np.ndarray, bbox_xywh, pts_m: np.ndarray, cam_K: np.ndarray) -> float:
    """sqrt(area of the projected model box / area of the given box): > 1 when the pose puts
    the object too close. T_m2c (4, 4) mm, pts_m (N, 3) mm, bbox [x, y, w, h] px."""
    w, h = float(bbox_xywh[2]), float(bbox_xywh[3])
    if w <= 0 or h <= 0:
        raise DataError(f"box {list(bbox_xywh)} has no area")
    uv = project_model(pts_m, T_m2c, cam_K)
    return float(np.sqrt(np.ptp(uv[:, 0]) * np.ptp(uv[:, 1]) / (w * h)))


@dataclass
class DepthCalibration:
    """Per object id: the factor the predicted translations are multiplied by, the number of
    images it was fitted on and the quartiles of their ratios (how noisy the fit was)."""

    scales: dict[int, float] = field(default_factory=dict)
    n: dict[int, int] = field(default_factory=dict)
    quartiles: dict[int, tuple[float, float]] = field(default_factory=dict)

    def apply(self, ests: list[PoseEstimate]) -> list[PoseEstimate]:
        """Estimates with t scaled along their rays (objects without a factor unchanged)."""
        out = []
        for e in ests:
            T = e.T_m2c.copy()
            T[:3, 3] *= self.scales.get(e.obj_id, 1.0)
            out.append(replace(e, T_m2c=T))
        return out

    def to_json(self) -> dict:
        return {"method": "median box ratio on unlabelled images", "objects": {
            str(k): {"scale": v, "n": self.n.get(k, 0), "quartiles": list(self.quartiles.get(k, (v, v)))}
            for k, v in self.scales.items()}}

    def save(self, path: str | Path) -> None:
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> "DepthCalibration":
        d = read_json(path)
        try:
            objs = d["objects"]
            cal = cls({int(k): float(v["scale"]) for k, v in objs.items()},
                      {int(k): int(v.get("n", 0)) for k, v in objs.items()},
                      {int(k): tuple(map(float, v["quartiles"])) for k, v in objs.items() if "quartiles" in v})
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise DataError(f"{path}: not a depth calibration ({e!r})") from None
        bad = {k: s for k, s in cal.scales.items() if not (0.5 < s < 2.0)}
        if bad:
            raise DataError(f"{path}: depth factors {bad} are outside (0.5, 2)")
        return cal


def fit_depth_calibration(pairs: list[tuple[PoseEstimate, list[float]]], points: dict[int, np.ndarray],
                          cam_Ks: dict[int, np.ndarray], min_images: int = 20) -> DepthCalibration:
    """Median box ratio per object over (estimate, its detection box) pairs of unlabelled images.

    points: {obj_id: model points (N, 3) mm}; cam_Ks: {im_id: (3, 3)}. Objects with fewer than
    ``min_images`` estimates keep the factor 1 (logged): a median of a few noisy ratios is no fit."""
    ratios: dict[int, list[float]] = {}
    for e, box in pairs:
        ratios.setdefault(e.obj_id, []).append(box_depth_ratio(e.T_m2c, box, points[e.obj_id], cam_Ks[e.im_id]))
    cal = DepthCalibration()
    for oid, r in sorted(ratios.items()):
        if len(r) < min_images:
            log.warning("object %d: %d images are too few for a depth calibration; factor 1", oid, len(r))
            continue
        q1, med, q3 = np.percentile(r, [25, 50, 75])
        cal.scales[oid], cal.n[oid], cal.quartiles[oid] = float(med), len(r), (float(q1), float(q3))
    return cal
