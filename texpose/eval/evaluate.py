"""Evaluate pose estimates (BOP results CSV) against a BOP dataset's ground truth.

Per object: ADD(-S) recall at 0.1 d (ADD for non-symmetric objects, ADD-S for
symmetric ones), proj-2D recall at 5 px, 5 cm 5 deg recall, AUC of the ADD(-S)
recall curve up to 0.1 d, mean re / te, median re and median z_pred / z_gt.
Symmetric objects measure re, te and proj-2D against the closest
symmetry-equivalent GT pose. Every GT instance of an evaluated image counts; a
missing estimate is a failure.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import trimesh

from ..data.bop import BopDataset, ModelInfo
from ..data.io import DataError
from ..data.results import PoseEstimate
from ..geometry.symmetry import symmetry_transforms
from .pose_metrics import AdiMetric, add_error, auc, proj2d_error, re_te, recall, recall_curve

# Bumped whenever evaluate()'s report changes, so that cached evaluations of the pipeline rerun
# (2: median_re_deg and median_z_ratio; 3: median_depth_error).
METRICS_VERSION = 3
# the per-object metrics that are also averaged over the objects (and shown by EvalReport.table)
MEAN_KEYS = ("add_s_recall", "proj2d_recall", "cm5deg5_recall", "auc_add_s", "mean_re_deg", "mean_te_mm",
             "median_re_deg", "median_z_ratio", "median_depth_error")


@dataclass
class EvalConfig:
    """What to evaluate and how."""

    split: str = "test"
    scene_ids: list[int] | None = None      # None: every scene that has results
    im_ids: list[int] | None = None         # None: every image with GT in those scenes
    obj_ids: list[int] | None = None        # None: every object that has results
    symmetric: list[int] | None = None      # None: from models_info symmetries
    add_threshold: float = 0.1              # x diameter
    proj2d_px: float = 5.0
    cm: float = 5.0
    deg: float = 5.0
    models_dir: str | None = None           # None: models_eval/ if present, else models/


@dataclass
class InstanceResult:
    scene_id: int
    im_id: int
    obj_id: int
    gt_idx: int
    found: bool
    add: float = np.inf
    adi: float = np.inf
    proj2d: float = np.inf
    re: float = np.inf
    te: float = np.inf
    z_ratio: float = np.nan   # z_pred / z_gt: a depth bias shows as a median away from 1


@dataclass
class EvalReport:
    per_object: dict[int, dict] = field(default_factory=dict)
    mean: dict = field(default_factory=dict)
    instances: list[InstanceResult] = field(default_factory=list)
    curves: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"per_object": {str(k): v for k, v in self.per_object.items()}, "mean": self.mean}

    def table(self) -> str:
        cols = ["n", *MEAN_KEYS]
        lines = ["obj   " + " ".join(f"{c:>15}" for c in cols)]
        rows = [(f"{k:<6d}", v) for k, v in sorted(self.per_object.items())] + [("mean  ", self.mean)]
        for name, v in rows:
            cells = []
            for c in cols:
                x = v.get(c, float("nan"))
                cells.append(f"{x:>15d}" if isinstance(x, int) else f"{x:>15.4f}")
            lines.append(name + " ".join(cells))
        return "\n".join(lines)


def load_eval_points(dataset: BopDataset, obj_id: int, models_dir: str | None = None) -> np.ndarray:
    """Model vertices (N, 3) mm used by the metrics (BOP: models_eval/)."""
    for d in ([models_dir] if models_dir else ["models_eval", "models"]):
        p = dataset.root / d / f"obj_{obj_id:06d}.ply"
        if p.is_file():
            m = trimesh.load(p, process=False, force="mesh")
            return np.asarray(m.vertices, dtype=np.float64)
    raise DataError(f"{dataset.root}: no model for object {obj_id} in models_eval/ or models/")


def _model_info(dataset: BopDataset, obj_id: int, pts: np.ndarray) -> ModelInfo:
    if obj_id in dataset.models_info:
        return dataset.models_info[obj_id]
    from ..geometry.mesh import model_diameter

    lo, hi = pts.min(0), pts.max(0)
    return ModelInfo(obj_id, model_diameter(pts), lo, hi - lo)


def evaluate(dataset: BopDataset, estimates: list[PoseEstimate], cfg: EvalConfig = EvalConfig()) -> EvalReport:
    """Match estimates to GT instances (greedy by score, per image and object) and score them."""
    by_key: dict[tuple[int, int, int], list[PoseEstimate]] = defaultdict(list)
    for e in estimates:
        by_key[(e.scene_id, e.im_id, e.obj_id)].append(e)
    scene_ids = cfg.scene_ids if cfg.scene_ids is not None else sorted({e.scene_id for e in estimates})
    obj_ids = set(cfg.obj_ids) if cfg.obj_ids is not None else {e.obj_id for e in estimates}
    if not scene_ids:
        raise DataError("no scene to evaluate: the results are empty and no --scene was given")

    metrics_cache: dict[int, tuple[np.ndarray, ModelInfo, AdiMetric, np.ndarray, bool]] = {}

    def model(oid):
        if oid not in metrics_cache:
            pts = load_eval_points(dataset, oid, cfg.models_dir)
            info = _model_info(dataset, oid, pts)
            sym = (oid in cfg.symmetric) if cfg.symmetric is not None else info.is_symmetric
            syms = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous, info.diameter) \
                if sym else np.eye(4)[None]
            metrics_cache[oid] = (pts, info, AdiMetric(pts), syms, sym)
        return metrics_cache[oid]

    results: list[InstanceResult] = []
    for sid in scene_ids:
        scene = dataset.scene(sid, cfg.split)
        ims = cfg.im_ids if cfg.im_ids is not None else sorted(scene.gt)
        for im in ims:
            if im not in scene.gt:
                raise DataError(f"{scene.path / 'scene_gt.json'}: no ground truth for image {im}")
            K = scene.camera(im).cam_K
            gts = [(k, g) for k, g in enumerate(scene.gt[im]) if g.obj_id in obj_ids]
            for oid in sorted({g.obj_id for _, g in gts}):
                pts, info, adi, syms, sym = model(oid)
                inst = [(k, g) for k, g in gts if g.obj_id == oid]
                ests = sorted(by_key.get((sid, im, oid), []), key=lambda e: -e.score)[:len(inst)]
                taken: set[int] = set()
                per_gt: dict[int, InstanceResult] = {}
                for e in ests:
                    # greedy: each estimate (best score first) takes the closest free GT instance
                    cands = []
                    for k, g in inst:
                        if k in taken:
                            continue
                        err = (adi(e.T_m2c, g.T_m2c)[0] if sym else add_error(e.T_m2c, g.T_m2c, pts)[0])
                        cands.append((err, k, g))
                    if not cands:
                        break
                    _, k, g = min(cands, key=lambda c: c[0])
                    taken.add(k)
                    T_gt_sym = g.T_m2c[None] @ syms  # GT composed with each symmetry (model-side)
                    T_e = np.broadcast_to(e.T_m2c, T_gt_sym.shape)
                    re, te = re_te(T_e, T_gt_sym)
                    p2d = proj2d_error(T_e, T_gt_sym, pts, K)
                    best = int(np.argmin(re + te / 10.0))  # closest equivalent GT: deg + cm
                    per_gt[k] = InstanceResult(sid, im, oid, k, True,
                                               add=float(add_error(e.T_m2c, g.T_m2c, pts)[0]),
                                               adi=float(adi(e.T_m2c, g.T_m2c)[0]),
                                               proj2d=float(p2d.min()), re=float(re[best]), te=float(te[best]),
                                               z_ratio=float(e.T_m2c[2, 3] / g.T_m2c[2, 3]))
                for k, g in inst:
                    results.append(per_gt.get(k, InstanceResult(sid, im, oid, k, False)))

    rep = EvalReport(instances=results)
    for oid in sorted({r.obj_id for r in results}):
        pts, info, _, _, sym = model(oid)
        rs = [r for r in results if r.obj_id == oid]
        err = np.array([r.adi if sym else r.add for r in rs])
        th = cfg.add_threshold * info.diameter
        re = np.array([r.re for r in rs])
        te = np.array([r.te for r in rs])
        z_ratio = np.array([r.z_ratio for r in rs])
        found = np.array([r.found for r in rs])

        def over_found(stat, x: np.ndarray) -> float:  # over the instances with an estimate; nan if none
            return float(stat(x[found])) if found.any() else float("nan")

        rep.per_object[oid] = {
            "n": len(rs), "n_found": int(found.sum()), "symmetric": bool(sym), "diameter": info.diameter,
            "add_s_recall": recall(err, th),
            "proj2d_recall": recall(np.array([r.proj2d for r in rs]), cfg.proj2d_px),
            "cm5deg5_recall": float(np.mean((re < cfg.deg) & (te < cfg.cm * 10.0))) if rs else 0.0,
            "auc_add_s": auc(err, th),
            "mean_re_deg": over_found(np.mean, re),
            "mean_te_mm": over_found(np.mean, te),
            "median_re_deg": over_found(np.median, re),
            "median_z_ratio": over_found(np.median, z_ratio),
            "median_depth_error": over_found(np.median, np.abs(z_ratio - 1.0)),  # |z_pred / z_gt - 1|
        }
        rep.curves[oid] = recall_curve(err / info.diameter, cfg.add_threshold)
    if rep.per_object:
        rep.mean = {k: float(np.nanmean([v[k] for v in rep.per_object.values()])) for k in MEAN_KEYS}
        rep.mean["n"] = int(sum(v["n"] for v in rep.per_object.values()))
    return rep
