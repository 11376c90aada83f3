"""GT masks, visible masks and scene_gt_info by ray casting (what bop_toolkit's
calc_gt_masks / calc_gt_info do), for datasets that lack them (e.g. LM-O here).

Visibility is decided by z-buffering the annotated models only (plus, optionally,
a measured depth map: a pixel is visible when the model surface is not behind the
measured depth by more than ``delta`` mm, as in bop_toolkit).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..geometry.mesh import load_mesh
from ..geometry.raycast import MeshRaycaster, raycast_scene
from .bop import BopDataset, BopScene, GTInfo, write_scene_gt_info
from .io import DataError, write_image


def bbox_from_mask(mask: np.ndarray) -> list[int]:
    """[x, y, w, h] of a boolean mask's pixels, [-1, -1, -1, -1] if empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def amodal_bbox(caster: MeshRaycaster, T_m2c: np.ndarray, cam_K: np.ndarray,
                height: int, width: int) -> list[int]:
    """bbox_obj: box of the full silhouette, even beyond the image borders
    (ray cast on a canvas 3x the image, as bop_toolkit does)."""
    K = np.array(cam_K, dtype=np.float64).reshape(3, 3).copy()
    K[0, 2] += width
    K[1, 2] += height
    res = caster.render_window(T_m2c, K, 3 * height, 3 * width, with_color=False)
    if res is None:
        return [-1, -1, -1, -1]
    (u0, v0, _, _), gb = res
    x, y, w, h = bbox_from_mask(gb.hit)
    if x < 0:
        return [-1, -1, -1, -1]
    return [x + u0 - width, y + v0 - height, w, h]


@dataclass
class InstanceMasks:
    mask: np.ndarray
    mask_visib: np.ndarray
    info: GTInfo


def compute_image_masks(casters: dict[int, MeshRaycaster], obj_ids: list[int], T_m2c_list: list[np.ndarray],
                        cam_K: np.ndarray, height: int, width: int, depth_mm: np.ndarray | None = None,
                        delta_mm: float = 15.0) -> list[InstanceMasks]:
    """Masks and gt_info for all instances of one image."""
    sc = raycast_scene([casters[o] for o in obj_ids], T_m2c_list, cam_K, height, width)
    out = []
    for i, (oid, T) in enumerate(zip(obj_ids, T_m2c_list)):
        full, visib = sc.masks[i], sc.masks_visib[i]
        valid = full.copy()
        if depth_mm is not None:
            has_depth = depth_mm > 0
            valid = full & has_depth
            # measured surface in front of the model by more than delta: occluded
            visib = visib & (~has_depth | (sc.depth_per_object[i] <= depth_mm + delta_mm))
        n_all, n_valid, n_vis = int(full.sum()), int(valid.sum()), int(visib.sum())
        info = GTInfo(bbox_obj=amodal_bbox(casters[oid], T, cam_K, height, width),
                      bbox_visib=bbox_from_mask(visib), px_count_all=n_all, px_count_valid=n_valid,
                      px_count_visib=n_vis, visib_fract=float(n_vis / n_all) if n_all > 0 else 0.0)
        out.append(InstanceMasks(full, visib, info))
    return out


def compute_scene_masks(dataset: BopDataset, scene: BopScene, out_dir: str | Path | None = None,
                        im_ids: list[int] | None = None, write_info: bool = True,
                        progress: bool = True) -> dict[int, list[GTInfo]]:
    """Write mask/ and mask_visib/ PNGs and scene_gt_info.json for a scene.

    ``out_dir`` defaults to the scene folder (use another one for read-only data).
    """
    out_dir = Path(out_dir) if out_dir is not None else scene.path
    if dataset.camera is None:
        raise DataError(f"{dataset.root / 'camera.json'}: file not found (needed for the image size)")
    H, W = dataset.camera.height, dataset.camera.width
    casters: dict[int, MeshRaycaster] = {}
    infos: dict[int, list[GTInfo]] = {}
    ids = im_ids if im_ids is not None else sorted(scene.gt)
    missing = [im for im in ids if im not in scene.gt]
    if missing:  # before any work, not a KeyError half-way
        have = sorted(scene.gt)
        span = f"{len(have)} images, ids {have[0]}..{have[-1]}" if have else "no images"
        raise DataError(f"{scene.path / 'scene_gt.json'}: no image {', '.join(map(str, missing[:10]))}"
                        f"{' ...' if len(missing) > 10 else ''} (asked for by --images); the scene has {span}")
    for im in tqdm(ids, desc=f"masks scene {scene.scene_id}", disable=not progress):
        gts = scene.gt[im]
        for g in gts:
            if g.obj_id not in casters:
                casters[g.obj_id] = MeshRaycaster(load_mesh(dataset.model_path(g.obj_id)))
        res = compute_image_masks(casters, [g.obj_id for g in gts], [g.T_m2c for g in gts],
                                  scene.camera(im).cam_K, H, W)
        for k, r in enumerate(res):
            write_image(out_dir / "mask" / f"{im:06d}_{k:06d}.png", r.mask.astype(np.uint8) * 255)
            write_image(out_dir / "mask_visib" / f"{im:06d}_{k:06d}.png", r.mask_visib.astype(np.uint8) * 255)
        infos[im] = [r.info for r in res]
    if write_info:
        write_scene_gt_info(out_dir / "scene_gt_info.json", infos)
    return infos
