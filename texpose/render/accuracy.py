"""Label accuracy of a rendered chunk against independent ray casting of the
same meshes (texpose.geometry.raycast): mask IoU, mask centroid offset, depth
error and reprojection error of the saved object coordinates."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.bop import read_scene_camera, read_scene_gt
from ..data.io import read_exr, read_image, read_mask
from ..geometry.camera import project_model
from ..geometry.raycast import MeshRaycaster, raycast_scene


@dataclass
class LabelAccuracy:
    """Worst cases over instances (IoU min, centroid max) and pooled pixel stats."""

    n_instances: int
    iou_min: float
    iou_mean: float
    centroid_px_max: float
    depth_mm_median: float
    depth_png_mm_median: float
    reproj_px_max: float
    amodal_iou_min: float


def chunk_accuracy(chunk: str | Path, casters: dict[int, MeshRaycaster],
                   min_px: int = 30) -> LabelAccuracy:
    """Compare mask_visib, depth, coords of every image in a chunk with a z-buffered
    ray cast of its instances (instances under ``min_px`` pixels are skipped for IoU)."""
    chunk = Path(chunk)
    gts, cams = read_scene_gt(chunk / "scene_gt.json"), read_scene_camera(chunk / "scene_camera.json")
    ious, amodal, cents, dd, ddp, rep = [], [], [], [], [], []
    for im in sorted(gts):
        K = cams[im].cam_K
        ex = read_exr(chunk / "coords" / f"{im:06d}.exr")
        H, W = ex["depth"].shape
        sc = raycast_scene([casters[g.obj_id] for g in gts[im]], [g.T_m2c for g in gts[im]], K, H, W)
        dpng = read_image(chunk / "depth" / f"{im:06d}.png").astype(np.float64) * cams[im].depth_scale
        for k, g in enumerate(gts[im]):
            m = read_mask(chunk / "mask_visib" / f"{im:06d}_{k:06d}.png")
            ma = read_mask(chunk / "mask" / f"{im:06d}_{k:06d}.png")
            r = sc.masks_visib[k]
            if r.sum() >= min_px:
                ious.append((m & r).sum() / max((m | r).sum(), 1))
                amodal.append((ma & sc.masks[k]).sum() / max((ma | sc.masks[k]).sum(), 1))
                ys, xs = np.nonzero(m)
                yr, xr = np.nonzero(r)
                cents.append(float(np.hypot(xs.mean() - xr.mean(), ys.mean() - yr.mean())))
            both = m & r
            dd.append(np.abs(ex["depth"][both] - sc.depth[both]))
            ddp.append(np.abs(dpng[both] - sc.depth[both]))
            ys, xs = np.nonzero(m)
            xyz = np.stack([ex["x"][m], ex["y"][m], ex["z"][m]], 1)
            if len(xyz):
                uv = project_model(xyz, g.T_m2c, K)
                rep.append(np.linalg.norm(uv - np.stack([xs, ys], 1), axis=1).max())
    dd = np.concatenate(dd) if dd else np.zeros(1)
    ddp = np.concatenate(ddp) if ddp else np.zeros(1)
    return LabelAccuracy(len(ious), float(min(ious, default=np.nan)), float(np.mean(ious) if ious else np.nan),
                         float(max(cents, default=np.nan)), float(np.median(dd)), float(np.median(ddp)),
                         float(max(rep, default=0.0)), float(min(amodal, default=np.nan)))
