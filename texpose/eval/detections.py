"""2D detection metrics as COCO / BOP's 2D detection evaluation: AP over IoU 0.5:0.95, AP50 and the
recall at IoU 0.5, per object and their means, on amodal boxes.

Targets: the (image, object) pairs of ``test_targets_bop19.json`` when the dataset has it (detections
of other pairs are not scored), else every image with ground truth; GT instances with ``visib_fract`` < ``min_visib`` (0.1) are "ignored": a
detection matched to one is neither a hit nor a false positive, and they are not counted in the
recall. Matching per image greedily in descending score, each detection to the unmatched GT box of
highest IoU (non-ignored first). AP: COCO's 101-point interpolated precision. Detections of a
``category_id`` the dataset does not know (no model, models_info entry or GT instance) are named in
a warning: they cannot be scored.
"""
from __future__ import annotations

import logging
from collections import defaultdict

import numpy as np

from ..data.bop import BopDataset
from ..data.detections import Detection
from .models import known_objects

log = logging.getLogger(__name__)

IOUS = np.round(np.arange(0.5, 0.951, 0.05), 2)


def box_iou(a, b) -> np.ndarray:
    """IoU of boxes a (N, 4) and b (M, 4), [x, y, w, h] -> (N, M)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 0] + a[:, None, 2], b[None, :, 0] + b[None, :, 2])
    y1 = np.minimum(a[:, None, 1] + a[:, None, 3], b[None, :, 1] + b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return inter / np.maximum(union, 1e-9)


def match_image(dets: list[Detection], gt: np.ndarray, ignore: np.ndarray, iou: float) -> list[int]:
    """Per detection (in descending score): 1 hit, 0 false positive, -1 matched an ignored instance."""
    order = sorted(range(len(dets)), key=lambda k: -dets[k].score)
    ious = box_iou([dets[k].bbox for k in order], gt) if len(gt) else np.zeros((len(dets), 0))
    taken = np.zeros(len(gt), bool)
    res = [0] * len(dets)
    for row, k in enumerate(order):
        for want_ignored in (False, True):  # a real instance before an ignored one (COCO)
            cand = np.where(~taken & (ignore == want_ignored) & (ious[row] >= iou))[0]
            if len(cand):
                j = cand[np.argmax(ious[row, cand])]
                taken[j] = True
                res[k] = -1 if want_ignored else 1
                break
    return res


def average_precision(scores: np.ndarray, hits: np.ndarray, n_gt: int) -> float:
    """COCO's 101-point interpolated AP of detections (score, hit 0/1) against n_gt instances."""
    if n_gt == 0 or len(scores) == 0:
        return 0.0
    o = np.argsort(-scores, kind="mergesort")
    tp = np.cumsum(hits[o])
    rec, prec = tp / n_gt, tp / np.arange(1, len(tp) + 1)
    prec = np.maximum.accumulate(prec[::-1])[::-1]  # the precision envelope
    idx = np.searchsorted(rec, np.linspace(0, 1, 101), side="left")
    return float(np.mean([prec[i] if i < len(prec) else 0.0 for i in idx]))


def evaluate_detections(dets: list[Detection], dataset: BopDataset, split: str = "test",
                        scene_ids: list[int] | None = None, obj_ids: list[int] | None = None,
                        min_visib: float = 0.1, im_ids: list[int] | None = None, source: str = "detections") -> dict:
    """{"per_object": {obj: {ap, ap50, ap75, recall50, n_gt, n_detections}}, "mean": {...}, ...} over the
    target images of the scenes (default: those of the detections), or only ``im_ids``; a target
    image without a detection of its object counts as missed. ``source`` names the detections in warnings."""
    targets = None
    if (dataset.root / "test_targets_bop19.json").is_file() and split == "test":
        targets = {(t.scene_id, t.im_id, t.obj_id) for t in dataset.targets()}
    scene_ids = scene_ids or sorted({d.scene_id for d in dets}) or dataset.scene_ids(split)
    by_image = defaultdict(list)
    for d in dets:
        by_image[(d.scene_id, d.im_id, d.obj_id)].append(d)
    gts: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
    annotated: set[int] = set()
    for sid in scene_ids:
        scene = dataset.scene(sid, split)
        annotated |= {g.obj_id for gl in scene.gt.values() for g in gl}
        for im, gl in scene.gt.items():
            if im_ids is not None and im not in im_ids:
                continue
            infos = scene.gt_info[im]
            for oid in {g.obj_id for g in gl}:
                if targets is not None and (sid, im, oid) not in targets:
                    continue
                sel = [k for k, g in enumerate(gl) if g.obj_id == oid]
                gts[(sid, im, oid)] = (np.array([infos[k].bbox_obj for k in sel], float).reshape(-1, 4),
                                       np.array([infos[k].visib_fract < min_visib for k in sel], bool))
    images = {(s, i) for s, i, _ in gts}
    known = known_objects(dataset) | annotated
    unknown = [d for d in dets if d.scene_id in scene_ids and d.obj_id not in known]
    if unknown:
        log.warning("%s: %d detections of unknown category_id(s) %s are not scored (the dataset's objects: %s)",
                    source, len(unknown), sorted({d.obj_id for d in unknown}), sorted(known))
    objs = obj_ids or sorted({o for _, _, o in gts})
    per = {}
    for oid in objs:
        # with targets only their (image, object) pairs are scored; else also detections of objects the
        # image does not show (false positives)
        extra = set() if targets is not None else {k for k in by_image if k[2] == oid and k[:2] in images}
        keys = sorted({k for k in gts if k[2] == oid} | extra)
        n_gt = int(sum((~gts[k][1]).sum() for k in keys if k in gts))
        aps, rec50, n_det = [], 0.0, 0
        for t in IOUS:
            scores, hits = [], []
            for k in keys:
                ds_ = by_image.get(k, [])
                gt, ign = gts.get(k, (np.zeros((0, 4)), np.zeros(0, bool)))
                for d, h in zip(ds_, match_image(ds_, gt, ign, float(t))):
                    if h >= 0:
                        scores.append(d.score)
                        hits.append(h)
            scores_a, hits_a = np.asarray(scores, float), np.asarray(hits, float)
            aps.append(average_precision(scores_a, hits_a, n_gt))
            if t == 0.5:
                rec50, n_det = (float(hits_a.sum()) / n_gt if n_gt else 0.0), len(scores)
        per[oid] = {"ap": float(np.mean(aps)), "ap50": aps[0], "ap75": aps[5], "recall50": rec50,
                    "n_gt": n_gt, "n_detections": n_det}
    keys = ("ap", "ap50", "ap75", "recall50")
    mean = {k: float(np.mean([v[k] for v in per.values()])) if per else 0.0 for k in keys}
    return {"per_object": per, "mean": mean, "targets": "test_targets_bop19.json" if targets else
            f"instances with visib_fract >= {min_visib}", "min_visib": min_visib, "n_images": len(images)}


def detection_table(ev: dict) -> str:
    rows = ["| object | AP | AP50 | AP75 | recall@0.5 | GT |", "|---|---|---|---|---|---|"]
    for o, v in ev["per_object"].items():
        rows.append(f"| {o} | {100 * v['ap']:.1f} | {100 * v['ap50']:.1f} | {100 * v['ap75']:.1f} | "
                    f"{100 * v['recall50']:.1f} | {v['n_gt']} |")
    m = ev["mean"]
    rows.append(f"| **mean** | {100 * m['ap']:.1f} | {100 * m['ap50']:.1f} | {100 * m['ap75']:.1f} | "
                f"{100 * m['recall50']:.1f} | |")
    return "\n".join(rows)


__all__ = ["box_iou", "match_image", "average_precision", "evaluate_detections", "detection_table", "IOUS"]
