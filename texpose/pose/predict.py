"""Inference: 2D boxes -> crops -> maps -> poses (PnP, head or hybrid) -> BOP results + masks.

Boxes come from a detections file (BOP/COCO-style JSON list of {scene_id,
image_id|im_id, category_id|obj_id, bbox [x, y, w, h], score}) or, for
benchmarking, from the GT amodal boxes (scene_gt_info bbox_obj) with a fixed
jitter seeded per (seed, scene, image, instance), so every method compared sees
the same boxes. Outputs: a BOP results CSV and the predicted visible masks in
mask_visib layout: OUT/SCENE/mask_visib/{im:06d}_{k:06d}.png (full image size,
k indexes the estimates of that image) plus OUT/SCENE/mask_visib_index.json.
"""
from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm import tqdm

from ..data.bop import BopDataset, BopScene
from ..data.detections import Detection
from ..data.io import DataError, read_json, write_image, write_json
from ..data.results import PoseEstimate, read_results, write_results
from .crops import input_and_output_crops, jitter_bbox, paste_mask
from ..runinfo import check_device
from .model import decode_site
from .pnp import PnPConfig, pose_from_maps
from .silhouette import fit_translation
from .train import load_checkpoint, model_from_checkpoint

if TYPE_CHECKING:
    from ..geometry.mesh import Mesh
    from .calibrate import DepthCalibration

POSE_MODES = ("pnp", "head", "hybrid")
REFINE_MODES = ("silhouette", "none")
# "auto" (the default): the silhouette fit where the model has the amodal mask. On held-out ray-cast crops of
# the duck it took the median depth error from 2.5 % to 0.9 % and ADD(-S) from 21 % to 52 % (22 min of
# training); on Blender renders 8.8 -> 12.5 %, on LM-O photos 7.9 -> 8.7 % (docs/experiments.md, 2026-12-21)


def gt_detections(scene: BopScene, obj_ids: list[int], im_ids: list[int] | None = None, seed: int = 0,
                  shift: float = 0.1, scale: float = 0.1, min_visib: float = 0.0) -> list[Detection]:
    """Ground-truth amodal boxes (scene_gt_info bbox_obj) with a fixed jitter: box centre
    shifted by U(-shift, shift) x size and size scaled by 1 + U(-scale, scale), the random
    numbers seeded by (seed, scene, image, instance) - the same boxes for every method."""
    if scene.gt_info is None:
        raise DataError(f"{scene.path / 'scene_gt_info.json'}: needed for ground-truth boxes")
    out = []
    for im in (im_ids if im_ids is not None else sorted(scene.gt)):
        gts, infos = scene.gt.get(im, []), scene.gt_info.get(im, [])
        for k, (g, inf) in enumerate(zip(gts, infos)):
            if g.obj_id not in obj_ids or inf.bbox_obj[2] <= 0 or inf.visib_fract < min_visib:
                continue
            rng = np.random.default_rng([seed, scene.scene_id, im, k])
            out.append(Detection(scene.scene_id, im, g.obj_id, jitter_bbox(inf.bbox_obj, rng, shift, scale).tolist()))
    return out


@dataclass
class CropPrediction:
    T_m2c: np.ndarray | None
    score: float
    mask_visib: np.ndarray       # (H, W) bool, full image
    time_s: float


class PosePredictor:
    """A trained PoseNet with its objects; ``predict(rgb, cam_K, bbox, obj_id)``."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu", mode: str = "pnp",
                 pnp: PnPConfig = PnPConfig(), meshes: "dict[int, Mesh] | None" = None, refine: str = "auto"):
        """``refine``: silhouette (fit the translation to the predicted amodal mask, rotation fixed:
        texpose.pose.silhouette; needs the model's amodal mask and ``meshes`` {obj_id: Mesh}), none, or auto
        (silhouette where the model has the amodal mask and the meshes are given, else none)."""
        if mode not in POSE_MODES + ("auto",):
            raise ValueError(f"pose mode must be one of {POSE_MODES} or 'auto', got {mode!r}")
        if refine not in REFINE_MODES + ("auto",):
            raise ValueError(f"refine must be one of {REFINE_MODES} or 'auto', got {refine!r}")
        ck = load_checkpoint(checkpoint, check_device(device))
        self.model, objects = model_from_checkpoint(ck, device, checkpoint)
        if mode == "auto":  # R from PnP, t from the head: the best of the three on LM-O (benchmarks/pose_modes.py)
            mode = "pnp" if self.model.patch_pnp is None else "hybrid"
        if mode != "pnp" and self.model.patch_pnp is None:
            raise DataError(f"{checkpoint}: mode {mode!r} needs a model trained with the Patch-PnP head")
        self.objects = {o.obj_id: o for o in objects}
        self.index = {o.obj_id: i for i, o in enumerate(objects)}
        self.device, self.mode, self.pnp = device, mode, pnp
        self.cfg = self.model.cfg
        can = self.cfg.amodal_mask and meshes is not None
        if refine == "auto":
            refine = "silhouette" if can else "none"
        if refine == "silhouette" and not can:
            raise DataError(f"{checkpoint}: refine 'silhouette' needs a model trained with the amodal mask "
                            f"(model.amodal_mask) and the object meshes")
        self.casters = {}
        if refine == "silhouette":
            from ..geometry.raycast import MeshRaycaster

            self.casters = {o: MeshRaycaster(meshes[o]) for o in self.objects if o in meshes}
        self.refine = refine

    @torch.no_grad()
    def predict_batch(self, rgb: np.ndarray, cam_K: np.ndarray, dets: list[Detection]) -> list[CropPrediction]:
        """Every detection of one image (H, W, 3) uint8 in one forward pass."""
        if not dets:
            return []
        H, W = rgb.shape[:2]
        S = self.cfg.input_size
        t0 = time.perf_counter()
        crops = [input_and_output_crops(d.bbox, S, self.cfg.pad_scale) for d in dets]
        imgs = np.stack([c_in.warp(rgb, antialias=True) for c_in, _ in crops])  # as the training crops
        x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float().div(255.0).to(self.device)
        oi = torch.tensor([self.index[d.obj_id] for d in dets], device=self.device)
        out = self.model(x, oi)
        prob = torch.sigmoid(out["mask_logits"])[:, 0].cpu().numpy()
        amodal = torch.sigmoid(out["amodal_logits"])[:, 0].cpu().numpy() if "amodal_logits" in out else None
        xyz = out["xyz"].permute(0, 2, 3, 1).cpu().numpy()
        T_head = None
        if "site" in out:
            K_crop = torch.from_numpy(np.stack([c.K(cam_K) for c, _ in crops])).float().to(self.device)
            diag = torch.tensor([self.objects[d.obj_id].nocs.diag for d in dets], device=self.device)
            T_head = decode_site(out["rot6d_allo"], out["site"], K_crop, S, diag).cpu().double().numpy()
        t_net = (time.perf_counter() - t0) / len(dets)
        res = []
        for i, d in enumerate(dets):
            t1 = time.perf_counter()
            c_in, c_out = crops[i]
            ob = self.objects[d.obj_id]
            T, score = None, float(prob[i][prob[i] > 0.5].mean()) if (prob[i] > 0.5).any() else 0.0
            if self.mode in ("pnp", "hybrid"):
                r = pose_from_maps(xyz[i], prob[i], c_out, cam_K, ob.nocs, self.pnp)
                T, score = r.T_m2c, r.score
                if self.mode == "hybrid" and T is not None:
                    T = T.copy()
                    T[:3, 3] = T_head[i][:3, 3]  # rotation from PnP, translation from the head (SITE)
                elif T is None and T_head is not None:
                    T = T_head[i]
            else:
                T = T_head[i]
            if T is not None and self.refine == "silhouette" and d.obj_id in self.casters:
                T = fit_translation(self.casters[d.obj_id], T, c_out.K(cam_K), amodal[i])
            mask = paste_mask(prob[i] > 0.5, c_out, H, W)
            res.append(CropPrediction(T, score * d.score, mask, t_net + time.perf_counter() - t1))
        return res


def predict_scene(predictor: PosePredictor, scene: BopScene, dets: list[Detection], out_dir: str | Path,
                  progress: bool = True) -> tuple[list[PoseEstimate], Path]:
    """Predict every detection of one scene; write masks (mask_visib layout) and their index.
    Returns the estimates (failed PnP: no estimate, which evaluation counts as a miss)."""
    out = Path(out_dir) / f"{scene.scene_id:06d}"
    by_im: dict[int, list[Detection]] = defaultdict(list)
    for d in dets:
        if d.obj_id not in predictor.index:
            raise DataError(f"detections ask for object {d.obj_id}; the model knows {sorted(predictor.index)}")
        by_im[d.im_id].append(d)
    ests: list[PoseEstimate] = []
    index = []
    for im in tqdm(sorted(by_im), desc=f"predict scene {scene.scene_id}", disable=not progress, leave=False):
        rgb = scene.rgb(im)
        t0 = time.perf_counter()
        preds = predictor.predict_batch(rgb, scene.camera(im).cam_K, by_im[im])
        # BOP'19: one time per image (every estimate of it), detection included
        t_im = time.perf_counter() - t0 + max([d.time for d in by_im[im] if d.time > 0], default=0.0)
        for k, (d, p) in enumerate(zip(by_im[im], preds)):
            name = f"{im:06d}_{k:06d}.png"
            write_image(out / "mask_visib" / name, p.mask_visib.astype(np.uint8) * 255)
            index.append({"im_id": im, "obj_id": d.obj_id, "est_idx": k, "file": f"mask_visib/{name}",
                          "score": p.score, "bbox": list(map(float, d.bbox)), "pose_found": p.T_m2c is not None})
            if p.T_m2c is not None:
                ests.append(PoseEstimate(scene.scene_id, im, d.obj_id, p.score, p.T_m2c, t_im))
    idx_path = out / "mask_visib_index.json"
    write_json(idx_path, {"scene_id": scene.scene_id, "masks": index})
    return ests, idx_path


def read_mask_index(path: str | Path) -> dict[tuple[int, int], list[Path]]:
    """mask_visib_index.json -> {(im_id, obj_id): [mask paths, best score first]}."""
    path = Path(path)
    d = read_json(path)
    out: dict[tuple[int, int], list[tuple[float, Path]]] = defaultdict(list)
    try:
        for r in d["masks"]:
            out[(int(r["im_id"]), int(r["obj_id"]))].append((-float(r["score"]), path.parent / r["file"]))
    except (KeyError, TypeError) as e:
        raise DataError(f"{path}: bad mask index ({e})") from None
    return {k: [p for _, p in sorted(v)] for k, v in out.items()}


def estimates_with_boxes(results_csv: str | Path, index_json: str | Path) -> list[tuple[PoseEstimate, list[float], Path]]:
    """One scene's prediction (results CSV + mask_visib_index.json of :func:`predict_scene`) ->
    (estimate, its detection box [x, y, w, h], its mask file) per estimate. The CSV lists the
    estimates in the index's order of the masks with a pose."""
    index_json = Path(index_json)
    d = read_json(index_json)
    try:
        sid = int(d["scene_id"])
        found = [(r, [float(x) for x in r["bbox"]], index_json.parent / r["file"]) for r in d["masks"]
                 if r["pose_found"]]
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(f"{index_json}: bad mask index ({e!r})") from None
    ests = [e for e in read_results(results_csv) if e.scene_id == sid]
    if len(found) != len(ests):
        raise DataError(f"{results_csv}: {len(ests)} estimates of scene {sid} but {len(found)} masks with a "
                        f"pose in {index_json}")
    for (r, _, _), e in zip(found, ests):
        if (int(r["im_id"]), int(r["obj_id"])) != (e.im_id, e.obj_id):
            raise DataError(f"{results_csv}: estimate of image {e.im_id} object {e.obj_id} where {index_json} "
                            f"has image {r['im_id']} object {r['obj_id']}")
    return [(e, box, f) for (_, box, f), e in zip(found, ests)]


def predict_dataset(checkpoint: str | Path, dataset: BopDataset, scene_ids: list[int], out_dir: str | Path,
                    split: str = "test", detections: list[Detection] | None = None, im_ids: list[int] | None = None,
                    obj_ids: list[int] | None = None, gt_box_seed: int = 0, device: str = "cpu",
                    mode: str = "pnp", results_name: str = "results.csv", progress: bool = True,
                    calibration: "DepthCalibration | None" = None, refine: str = "auto",
                    pnp: PnPConfig = PnPConfig()) -> Path:
    """Predict poses and masks for scenes of a BOP dataset; returns the results CSV path.
    ``calibration``: scale the translations by its per-object depth factors (pose/calibrate.py);
    ``refine``: :class:`PosePredictor`'s translation refinement (the dataset's models; ``auto``: silhouette
    where the model has the amodal mask and the dataset holds the models, else none)."""
    meshes = None
    if refine != "none":
        from ..geometry.mesh import load_mesh

        ck = load_checkpoint(checkpoint)
        try:
            paths = {o: dataset.model_path(o) for o in obj_ids or ck["obj_ids"]}
        except DataError:
            if refine != "auto":
                raise
            paths = None  # auto: no fit where the dataset holds no models (e.g. a loop's own renders)
        if refine == "auto" and not ck["model_config"].get("amodal_mask"):
            paths = None
        if paths is None:
            refine = "none"
        else:
            meshes, refine = {o: load_mesh(p) for o, p in paths.items()}, "silhouette"
    pred = PosePredictor(checkpoint, device, mode, pnp, meshes, refine)
    obj_ids = obj_ids or sorted(pred.index)
    ests: list[PoseEstimate] = []
    for sid in scene_ids:
        scene = dataset.scene(sid, split)
        if detections is None:
            dets = gt_detections(scene, obj_ids, im_ids, gt_box_seed)
        else:
            dets = [d for d in detections if d.scene_id == sid and d.obj_id in obj_ids
                    and (im_ids is None or d.im_id in im_ids)]
        e, _ = predict_scene(pred, scene, dets, out_dir, progress)
        ests += e
    path = Path(out_dir) / results_name
    write_results(path, calibration.apply(ests) if calibration is not None else ests)
    return path
