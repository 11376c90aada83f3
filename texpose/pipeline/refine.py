"""Render-and-compare pose refinement for the pseudo-pose baseline (the paper's Fig. 3 left).

A local search over the 6 degrees of freedom (camera-frame rotation about the object
centre, lateral translation, relative depth) that maximises the IoU between the CAD
silhouette at the pose (ray cast) and the estimator's own predicted visible mask, at a
reduced image scale. Coordinate steps, best improvement first; steps halve when no move
improves. No ground truth is read.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import scaled_K
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import axis_angle_to_matrix


@dataclass
class RefineConfig:
    max_evals: int = 150           # silhouette renders per instance
    scale: float = 0.5             # image scale of the comparison
    rot_deg: float = 4.0           # initial steps
    lateral_mm: float = 4.0
    depth_frac: float = 0.03
    min_step_frac: float = 0.1     # stop when the steps shrank below this fraction of the initial ones
    align_iters: int = 3           # coarse translation alignment (centroid + area) before the search


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p = (rx, ry, rz deg, dx, dy mm, dz relative): rotation about the object centre in the camera frame."""
    out = T.copy()
    if np.any(p[:3]):
        out[:3, :3] = axis_angle_to_matrix(np.radians(p[:3])) @ T[:3, :3]
    out[0, 3] += p[3]
    out[1, 3] += p[4]
    out[2, 3] *= 1.0 + p[5]
    return out


def silhouette_iou(caster: MeshRaycaster, T: np.ndarray, K: np.ndarray, mask: np.ndarray) -> float:
    h, w = mask.shape
    sil = caster.render(T, K, h, w, with_color=False).hit
    inter = np.logical_and(sil, mask).sum()
    union = np.logical_or(sil, mask).sum()
    return float(inter / union) if union else 0.0


def _align_moments(caster: MeshRaycaster, T0: np.ndarray, K: np.ndarray, m: np.ndarray,
                   iters: int) -> tuple[np.ndarray, float]:
    """Coarse translation: move the silhouette's centroid onto the mask's and scale the depth by the
    square root of their area ratio; each step kept only if the IoU improves. Returns (T, IoU of T0)."""
    h, w = m.shape
    T = T0.copy()
    iou0 = best = silhouette_iou(caster, T, K, m)
    vm, um = np.nonzero(m)
    for _ in range(iters):
        sil = caster.render(T, K, h, w, with_color=False).hit
        if not sil.any():
            break
        vs, us = np.nonzero(sil)
        z = T[2, 3]
        cand = T.copy()
        cand[0, 3] += (um.mean() - us.mean()) * z / K[0, 0]
        cand[1, 3] += (vm.mean() - vs.mean()) * z / K[1, 1]
        ratio = np.sqrt(len(us) / max(len(um), 1))
        cand[:3, 3] *= float(np.clip(ratio, 0.7, 1.4))  # along the viewing ray: keeps the centroid
        v = silhouette_iou(caster, cand, K, m)
        if v <= best + 1e-6:
            break
        T, best = cand, v
    return T, iou0


def refine_pose(caster: MeshRaycaster, T0: np.ndarray, cam_K: np.ndarray, mask: np.ndarray,
                cfg: RefineConfig = RefineConfig()) -> tuple[np.ndarray, float, float]:
    """Refine T0 (4, 4, mm) against the full-image boolean mask (H, W).
    Returns (T, IoU before, IoU after)."""
    H, W = mask.shape
    s = cfg.scale
    hs, ws = max(1, int(round(H * s))), max(1, int(round(W * s)))
    m = cv2.resize(mask.astype(np.float32), (ws, hs), interpolation=cv2.INTER_AREA) > 0.5
    K = scaled_K(cam_K, ws / W)
    if not m.any():
        return T0, 0.0, 0.0
    T0, best0 = _align_moments(caster, T0, K, m, cfg.align_iters)
    x = np.zeros(6)
    step0 = np.array([cfg.rot_deg] * 3 + [cfg.lateral_mm] * 2 + [cfg.depth_frac])
    step = step0.copy()
    best = silhouette_iou(caster, T0, K, m)
    iou0, n = best0, 1
    while n < cfg.max_evals and np.all(step > cfg.min_step_frac * step0 - 1e-12):
        cand = None
        for i in range(6):
            for sgn in (1.0, -1.0):
                y = x.copy()
                y[i] += sgn * step[i]
                v = silhouette_iou(caster, _apply(T0, y), K, m)
                n += 1
                if v > best + 1e-6 and (cand is None or v > cand[0]):
                    cand = (v, y)
                if n >= cfg.max_evals:
                    break
            if n >= cfg.max_evals:
                break
        if cand is None:
            step = step * 0.5
        else:
            best, x = cand
    return _apply(T0, x), iou0, best
