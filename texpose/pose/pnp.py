"""Pose from the predicted maps: RANSAC-PnP on the masked dense correspondences.

GDR-Net's test setting: cv2.solvePnPRansac with EPnP, 100 iterations, 3 px
(measured in full-image pixels), then Levenberg-Marquardt refinement on the
inliers (cv2.solvePnPRefineLM). The 2D points are the output-grid pixel centres
mapped back to the image with the crop's exact affine map.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import ZoomCrop
from ..geometry.conventions import make_T
from .crops import NocsBox


@dataclass
class PnPConfig:
    mask_threshold: float = 0.5
    iterations: int = 100
    reprojection_px: float = 3.0
    confidence: float = 0.99
    min_points: int = 6
    max_points: int = 1024     # subsample (evenly, deterministic) above this: time grows with N
    refine: bool = True
    erode: int = 0             # px of the mask's border left out: there the xyz maps blur into the background


@dataclass
class PnPResult:
    T_m2c: np.ndarray | None
    n_points: int
    n_inliers: int
    score: float


def correspondences(xyz_nocs: np.ndarray, mask_prob: np.ndarray, out_crop: ZoomCrop, nocs_box: NocsBox,
                    threshold: float = 0.5, erode: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masked (N, 3) model points mm, (N, 2) image pixels and (N,) mask probabilities from
    maps xyz_nocs (s, s, 3), mask_prob (s, s) on the grid of ``out_crop`` (the mask eroded by
    ``erode`` px unless that leaves fewer than a quarter of its pixels)."""
    s = out_crop.out_size
    if xyz_nocs.shape != (s, s, 3) or mask_prob.shape != (s, s):
        raise ValueError(f"maps must be ({s}, {s}, 3) and ({s}, {s}), got {xyz_nocs.shape}, {mask_prob.shape}")
    m = mask_prob > threshold
    if erode > 0:
        inner = cv2.erode(m.astype(np.uint8), np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)).astype(bool)
        if inner.sum() >= 0.25 * m.sum():
            m = inner
    vv, uu = np.nonzero(m)
    uv_crop = np.stack([uu, vv], 1).astype(np.float64)
    A_inv = np.linalg.inv(out_crop.A)
    uv_img = uv_crop @ A_inv[:2, :2].T + A_inv[:2, 2]
    return nocs_box.to_model(xyz_nocs[vv, uu]), uv_img, mask_prob[vv, uu]


def solve_pnp(pts_m: np.ndarray, uv: np.ndarray, cam_K: np.ndarray, cfg: PnPConfig = PnPConfig(),
              weights: np.ndarray | None = None) -> PnPResult:
    """RANSAC-EPnP + LM refinement on inliers. T_m2c None when it fails."""
    n = len(pts_m)
    if n < cfg.min_points:
        return PnPResult(None, n, 0, 0.0)
    if n > cfg.max_points:
        sel = np.linspace(0, n - 1, cfg.max_points).round().astype(int)
        pts_m, uv = pts_m[sel], uv[sel]
        weights = None if weights is None else weights[sel]
    obj = np.ascontiguousarray(pts_m, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    K = np.asarray(cam_K, dtype=np.float64)
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, None, iterationsCount=cfg.iterations,
                                                 reprojectionError=cfg.reprojection_px, confidence=cfg.confidence,
                                                 flags=cv2.SOLVEPNP_EPNP)
    except cv2.error:
        ok = False
    if not ok or inl is None or len(inl) < 4:
        return PnPResult(None, len(obj), 0, 0.0)
    inl = inl.ravel()
    if cfg.refine and len(inl) >= 6:
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.ravel()
    if t[2] <= 0:
        return PnPResult(None, len(obj), len(inl), 0.0)
    frac = len(inl) / len(obj)
    w = float(np.mean(weights[inl])) if weights is not None else 1.0
    return PnPResult(make_T(R, t), len(obj), len(inl), frac * w)


def pose_from_maps(xyz_nocs: np.ndarray, mask_prob: np.ndarray, out_crop: ZoomCrop, cam_K: np.ndarray,
                   nocs_box: NocsBox, cfg: PnPConfig = PnPConfig()) -> PnPResult:
    """Maps (s, s, 3) NOCS and (s, s) visible-mask probability -> T_m2c via :func:`solve_pnp`."""
    pts, uv, w = correspondences(xyz_nocs, mask_prob, out_crop, nocs_box, cfg.mask_threshold, cfg.erode)
    return solve_pnp(pts, uv, cam_K, cfg, w)
