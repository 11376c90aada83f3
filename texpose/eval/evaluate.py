"""Evaluate pose estimates (BOP results CSV) against a BOP dataset's ground truth.

Per object: ADD(-S) recall at 0.1 d (ADD for non-symmetric objects, ADD-S for
symmetric ones), proj-2D recall at 5 px, 5 cm 5 deg recall, AUC of the ADD(-S)
recall curve up to 0.1 d, mean re / te, median re and median z_pred / z_gt.
Symmetric objects measure re, te and proj-2D against the closest
symmetry-equivalent GT pose. Every GT instance of an evaluated image counts; a
missing estimate is a failure: results without an estimate of the evaluated images
score recall 0 (over every annotated object when no object is given), not nan.

Estimates that cannot be scored - of an object the dataset does not know, of an image
without ground truth, of an object its image does not show - are counted and named in a
warning; when none of the estimates to evaluate can be scored, that is an error.
"""
from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from ..data.bop import BopDataset, BopScene, ModelInfo
from ..data.io import DataError
from ..data.results import PoseEstimate
from ..geometry.symmetry import symmetry_transforms
# load_eval_points: imported from here too
from .models import known_objects, load_eval_points, model_info  # noqa: F401
from .pose_metrics import AdiMetric, add_error, auc, proj2d_error, re_te, recall, recall_curve

log = logging.getLogger(__name__)

# Bumped whenever evaluate()'s report changes, so that cached evaluations of the pipeline rerun
# (2: median_re_deg and median_z_ratio; 3: median_depth_error; 4: BOP'19 AR).
METRICS_VERSION = 4
# the per-object metrics that are also averaged over the objects (and shown by EvalReport.table)
BOP19_KEYS = ("ar", "ar_vsd", "ar_mssd", "ar_mspd")
MEAN_KEYS = ("add_s_recall", "proj2d_recall", "cm5deg5_recall", "auc_add_s", "mean_re_deg", "mean_te_mm",
             "median_re_deg", "median_z_ratio", "median_depth_error")
# why an estimate cannot be scored (EvalReport.unscored's keys), as the messages say it
UNSCORED = {"scene_not_in_dataset": "of scenes the dataset's split does not have",
            "unknown_object": "of objects the dataset has no model or models_info entry for",
            "image_without_gt": "of images without ground truth in their scene",
            "object_not_in_image": "of objects their image's ground truth does not show"}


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
    bop19: bool = False                     # also BOP'19's VSD / MSSD / MSPD recalls and AR (texpose.eval.bop19)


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
    bop19: dict | None = None  # Bop19Result.to_json(): the scores over all targets
    n_estimates: int = 0       # estimates of the evaluated scenes, images and objects
    # of those, the ones that could not be scored: UNSCORED reason -> [(scene_id, im_id, obj_id)]
    unscored: dict[str, list[tuple[int, int, int]]] = field(default_factory=dict)

    def to_json(self) -> dict:
        out = {"per_object": {str(k): v for k, v in self.per_object.items()}, "mean": self.mean}
        if self.bop19 is not None:
            out["bop19"] = self.bop19
        if self.unscored:
            out["unscored"] = {k: len(v) for k, v in self.unscored.items()}
        return out

    def table(self) -> str:
        cols = ["n", *MEAN_KEYS]
        if self.bop19 is not None:  # next to ADD(-S)
            cols[2:2] = [k for k in BOP19_KEYS if not (k == "ar_vsd" and self.bop19["ar_vsd"] is None)]
        lines = ["obj   " + " ".join(f"{c:>15}" for c in cols)]
        rows = [(f"{k:<6d}", v) for k, v in sorted(self.per_object.items())] + [("mean  ", self.mean)]
        for name, v in rows:
            cells = []
            for c in cols:
                x = v.get(c, float("nan"))
                cells.append(f"{'n/a':>15}" if x is None else f"{x:>15d}" if isinstance(x, int) else f"{x:>15.4f}")
            lines.append(name + " ".join(cells))
        if self.bop19 is not None:
            b = self.bop19
            vsd = "n/a" if b["ar_vsd"] is None else f"{b['ar_vsd']:.4f}"
            lines.append(f"BOP'19 over {b['n_targets']} targets: AR {b['ar']:.4f} (mean of {', '.join(b['ar_over'])}); "
                         f"AR_VSD {vsd}, AR_MSSD {b['ar_mssd']:.4f}, AR_MSPD {b['ar_mspd']:.4f}")
            lines += [f"  {n}" for n in b["notes"] if n.startswith("VSD")]
        return "\n".join(lines)


def unscored_estimates(scenes: dict[int, BopScene], estimates: list[PoseEstimate],
                       known: set[int]) -> dict[str, list[tuple[int, int, int]]]:
    """The estimates no GT instance can score, by reason (UNSCORED); ``scenes``: the evaluated ones."""
    out: dict[str, list[tuple[int, int, int]]] = defaultdict(list)
    for e in estimates:
        gts = scenes[e.scene_id].gt.get(e.im_id) if e.scene_id in scenes else None
        why = ("scene_not_in_dataset" if e.scene_id not in scenes else "unknown_object" if e.obj_id not in known
               else "image_without_gt" if gts is None
               else None if any(g.obj_id == e.obj_id for g in gts) else "object_not_in_image")
        if why is not None:
            out[why].append((e.scene_id, e.im_id, e.obj_id))
    return dict(out)


def unscored_message(unscored: dict[str, list[tuple[int, int, int]]], first: int = 3) -> str:
    """'2 of objects ... (scene 2 image 3 object 99, ...); 1 of images ...'"""
    parts = []
    for why, rows in unscored.items():
        named = ", ".join(f"scene {s} image {i} object {o}" for s, i, o in rows[:first])
        parts.append(f"{len(rows)} {UNSCORED[why]} ({named}{', ...' if len(rows) > first else ''})")
    return "; ".join(parts)


def evaluate(dataset: BopDataset, estimates: list[PoseEstimate], cfg: EvalConfig = EvalConfig(),
             source: str = "estimates") -> EvalReport:
    """Match estimates to GT instances (greedy by score, per image and object) and score them.

    ``source`` names the estimates (the results file) in warnings and errors. Estimates outside
    ``cfg``'s scenes, images and objects are left out; of the others, those that cannot be scored
    are named in a warning, and if none can be scored that is a DataError."""
    scene_ids = cfg.scene_ids if cfg.scene_ids is not None else sorted({e.scene_id for e in estimates})
    if not scene_ids:
        raise DataError("no scene to evaluate: the results are empty and no --scene was given")
    # scenes asked for must exist; scenes that only the results name are rows that cannot be scored
    have = set(scene_ids) if cfg.scene_ids is not None else set(dataset.scene_ids(cfg.split))
    scenes = {sid: dataset.scene(sid, cfg.split) for sid in scene_ids if sid in have}
    images: dict[int, list[int]] = {}
    for sid, scene in scenes.items():
        images[sid] = cfg.im_ids if cfg.im_ids is not None else sorted(scene.gt)
        for im in images[sid]:
            if im not in scene.gt:
                raise DataError(f"{scene.path / 'scene_gt.json'}: no ground truth for image {im}")
    known = known_objects(dataset, cfg.models_dir)
    obj_ids = set(cfg.obj_ids) if cfg.obj_ids is not None else {e.obj_id for e in estimates} & known
    if cfg.obj_ids is None and not obj_ids:  # no (known) object in the results: every GT instance is a miss
        obj_ids = {g.obj_id for sid, scene in scenes.items() for im in images[sid] for g in scene.gt[im]}
    todo = [e for e in estimates if e.scene_id in scene_ids and (cfg.im_ids is None or e.im_id in cfg.im_ids)
            and (cfg.obj_ids is None or e.obj_id in obj_ids)]
    unscored = unscored_estimates(scenes, todo, known)
    n_unscored = sum(len(v) for v in unscored.values())
    if todo and n_unscored == len(todo):
        raise DataError(f"{source}: none of the {len(todo)} estimates to evaluate can be scored: "
                        f"{unscored_message(unscored)}")
    if n_unscored:
        log.warning("%s: %d of %d estimates cannot be scored and are ignored: %s", source, n_unscored, len(todo),
                    unscored_message(unscored))
    by_key: dict[tuple[int, int, int], list[PoseEstimate]] = defaultdict(list)
    for e in todo:
        by_key[(e.scene_id, e.im_id, e.obj_id)].append(e)

    metrics_cache: dict[int, tuple[np.ndarray, ModelInfo, AdiMetric, np.ndarray, bool]] = {}

    def model(oid):
        if oid not in metrics_cache:
            pts = load_eval_points(dataset, oid, cfg.models_dir)
            info = model_info(dataset, oid, pts)
            sym = (oid in cfg.symmetric) if cfg.symmetric is not None else info.is_symmetric
            syms = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous, info.diameter) \
                if sym else np.eye(4)[None]
            metrics_cache[oid] = (pts, info, AdiMetric(pts), syms, sym)
        return metrics_cache[oid]

    results: list[InstanceResult] = []
    for sid, scene in scenes.items():
        for im in images[sid]:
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

    if not results:
        raise DataError(f"no ground-truth instance of object(s) {sorted(obj_ids)} in the evaluated images of "
                        f"scene(s) {sorted(scenes)}")
    rep = EvalReport(instances=results, n_estimates=len(todo), unscored=unscored)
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
    if cfg.bop19 and rep.per_object:
        from .bop19 import evaluate_bop19

        b = evaluate_bop19(dataset, estimates, cfg.split, sorted(scenes), cfg.im_ids, set(rep.per_object),
                           models={o: (m[0], m[1]) for o, m in metrics_cache.items()})
        if b is not None:
            rep.bop19 = b.to_json()
        for oid, v in (rep.per_object.items() if b is not None else ()):
            v.update({k: b.per_object.get(oid, {}).get(k, 0.0) for k in BOP19_KEYS})
            if b.ar_vsd is None:
                v["ar_vsd"] = None
    keys = MEAN_KEYS + (BOP19_KEYS if rep.bop19 is not None else ())
    rep.mean = {k: (_nanmean([v[k] for v in rep.per_object.values()])
                    if all(v[k] is not None for v in rep.per_object.values()) else None) for k in keys}
    rep.mean["n"] = int(sum(v["n"] for v in rep.per_object.values()))
    return rep


def _nanmean(xs: list[float]) -> float:
    """The mean over the objects that have the value (nan where none has: no estimate found)."""
    xs = [x for x in xs if not np.isnan(x)]
    return float(np.mean(xs)) if xs else float("nan")
