"""Pose error functions (bop_toolkit's definitions, vectorised over many poses).

All inputs in mm; poses T (P, 4, 4) or R (P, 3, 3) + t (P, 3); model points (N, 3).
ADD-S uses one KD-tree of the model points: for each estimate, the points are moved
into the GT model frame, R_g^T (R_e p + t_e - t_g), and matched to their nearest
model point; rigid motions preserve distances, so this equals BOP's ADI.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.rotations import rotation_error_deg

_CHUNK = 2_000_000  # points x poses per block, to bound memory


def _as_batch(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return T[None] if T.ndim == 2 else T


def add_error(T_est: np.ndarray, T_gt: np.ndarray, pts_m: np.ndarray) -> np.ndarray:
    """ADD: mean distance between model points at the two poses. (P,) mm."""
    Te, Tg = _as_batch(T_est), _as_batch(T_gt)
    pts = np.asarray(pts_m, dtype=np.float64)
    dR = Te[:, :3, :3] - Tg[:, :3, :3]
    dt = Te[:, :3, 3] - Tg[:, :3, 3]
    out = np.empty(len(Te))
    step = max(1, _CHUNK // max(len(pts), 1))
    for i in range(0, len(Te), step):
        diff = pts @ np.swapaxes(dR[i:i + step], 1, 2) + dt[i:i + step, None, :]  # batched BLAS
        out[i:i + step] = np.linalg.norm(diff, axis=-1).mean(1)
    return out


class AdiMetric:
    """ADD-S (ADI) with a KD-tree built once per model."""

    def __init__(self, pts_m: np.ndarray):
        self.pts = np.asarray(pts_m, dtype=np.float64)
        self.tree = cKDTree(self.pts)

    def __call__(self, T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
        Te, Tg = _as_batch(T_est), _as_batch(T_gt)
        # relative motion into the GT model frame: R_g^T (R_e p + t_e - t_g)
        Rg_t = np.swapaxes(Tg[:, :3, :3], 1, 2)
        R_rel = Rg_t @ Te[:, :3, :3]
        t_rel = np.einsum("pij,pj->pi", Rg_t, Te[:, :3, 3] - Tg[:, :3, 3])
        n = len(self.pts)
        out = np.empty(len(Te))
        step = max(1, _CHUNK // max(n, 1))
        for i in range(0, len(Te), step):
            q = self.pts @ np.swapaxes(R_rel[i:i + step], 1, 2) + t_rel[i:i + step, None, :]
            # one batched query: thread start-up per small query costs more than the search
            d, _ = self.tree.query(q.reshape(-1, 3), k=1, workers=-1 if q.shape[0] * n > 200_000 else 1)
            out[i:i + step] = d.reshape(-1, n).mean(1)
        return out


def adi_error(T_est: np.ndarray, T_gt: np.ndarray, pts_m: np.ndarray) -> np.ndarray:
    """ADD-S: mean distance to the nearest model point. (P,) mm."""
    return AdiMetric(pts_m)(T_est, T_gt)


def proj2d_error(T_est: np.ndarray, T_gt: np.ndarray, pts_m: np.ndarray, cam_K: np.ndarray) -> np.ndarray:
    """Mean reprojection distance in pixels. cam_K (3, 3) or (P, 3, 3). (P,)"""
    Te, Tg = _as_batch(T_est), _as_batch(T_gt)
    K = np.asarray(cam_K, dtype=np.float64)
    K = np.broadcast_to(K, (len(Te), 3, 3)) if K.ndim == 2 else K
    pts = np.asarray(pts_m, dtype=np.float64)
    out = np.empty(len(Te))
    step = max(1, _CHUNK // max(len(pts), 1))
    for i in range(0, len(Te), step):
        sl = slice(i, i + step)

        def proj(T):
            pc = pts @ np.swapaxes(T[sl, :3, :3], 1, 2) + T[sl, None, :3, 3]
            uvw = pc @ np.swapaxes(K[sl], 1, 2)
            return uvw[..., :2] / uvw[..., 2:3]

        out[sl] = np.linalg.norm(proj(Te) - proj(Tg), axis=-1).mean(1)
    return out


def re_te(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (deg) and translation error (mm), each (P,)."""
    Te, Tg = _as_batch(T_est), _as_batch(T_gt)
    re = rotation_error_deg(Te[:, :3, :3], Tg[:, :3, :3])
    te = np.linalg.norm(Te[:, :3, 3] - Tg[:, :3, 3], axis=-1)
    return re, te


def recall(errors: np.ndarray, threshold: float | np.ndarray) -> float:
    """Fraction of errors strictly below the threshold (NaN / inf count as failures)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return 0.0
    return float(np.mean(np.nan_to_num(e, nan=np.inf) < threshold))


def recall_curve(errors: np.ndarray, max_threshold: float, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds (n,) in (0, max_threshold] and recalls (n,)."""
    ths = np.linspace(max_threshold / n, max_threshold, n)
    e = np.nan_to_num(np.asarray(errors, dtype=np.float64), nan=np.inf)
    if e.size == 0:
        return ths, np.zeros(n)
    return ths, (e[None, :] < ths[:, None]).mean(1)


def auc(errors: np.ndarray, max_threshold: float, n: int = 100) -> float:
    """Area under the recall curve up to ``max_threshold``, normalised to [0, 1]."""
    _, r = recall_curve(errors, max_threshold, n)
    return float(r.mean())


def sym_points(pts_m: np.ndarray, syms: np.ndarray) -> np.ndarray:
    """The model points moved by each symmetry transform: (S, N, 3) from (N, 3) and (S, 4, 4)."""
    pts = np.asarray(pts_m, dtype=np.float64)
    return pts[None] @ np.swapaxes(syms[:, :3, :3], 1, 2) + syms[:, None, :3, 3]


def mssd_mspd(T_est: np.ndarray, T_gt: np.ndarray, pts_m: np.ndarray, pts_sym: np.ndarray,
              cam_K: np.ndarray) -> tuple[float, float]:
    """BOP's MSSD (mm) and MSPD (px) of one estimate: the maximum distance over the model points
    between the estimate and the GT composed with a symmetry S, minimised over S (each error
    separately, as bop_toolkit). ``pts_sym`` (S, N, 3) from :func:`sym_points`."""
    Te, Tg = np.asarray(T_est, np.float64), np.asarray(T_gt, np.float64)
    K = np.asarray(cam_K, np.float64)
    pe = pts_m @ Te[:3, :3].T + Te[:3, 3]                     # (N, 3) camera frame
    pg = pts_sym @ Tg[:3, :3].T + Tg[:3, 3]                   # (S, N, 3): T_gt S x
    mssd = float(np.sqrt(((pe[None] - pg) ** 2).sum(-1).max(1)).min())

    def proj(p):
        uvw = p @ K.T
        return uvw[..., :2] / uvw[..., 2:3]

    mspd = float(np.sqrt(((proj(pe)[None] - proj(pg)) ** 2).sum(-1).max(1)).min())
    return mssd, mspd
