"""Depth from geometry: the translation refined, rotation fixed, by fitting the model's silhouette to
the predicted (amodal) mask.

A global regression of depth from a 64 px crop is not precise enough for ADD(-S) at 0.1 d, which needs
about 1 % of depth for the small LineMOD objects at LM-O's distances (1 % of the duck's depth is 0.4 px
of its width at 64 px). The silhouette's area sums every pixel of the mask: with the rotation fixed,
the projected area scales with (z0 / z)^2 and its centroid moves with the projected centre, so matching
the area and centroid of the model's area-sampled silhouette to the soft area and centroid of the
predicted mask gives the depth and the lateral position from hundreds of pixels at once.
"""
from __future__ import annotations

import numpy as np

from ..geometry.raycast import MeshRaycaster
from .synth import box_down, supersample_K


def _area_centroid(w: np.ndarray) -> tuple[float, np.ndarray]:
    """Sum and centroid (u, v) of weights (s, s) on a pixel grid (pixel centres at integers)."""
    a = float(w.sum())
    if a <= 0:
        return 0.0, np.zeros(2)
    v, u = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    return a, np.array([(w * u).sum(), (w * v).sum()]) / a


def fit_translation(caster: MeshRaycaster, T_m2c: np.ndarray, K_grid: np.ndarray, prob: np.ndarray,
                    iterations: int = 2, supersample: int = 4, min_area: float = 8.0,
                    max_change: float = 0.3) -> np.ndarray:
    """T_m2c (4, 4) with its translation moved so that the model's silhouette on the grid of intrinsics
    ``K_grid`` (s x s, ``supersample``^2 rays per pixel) has the soft area and centroid of ``prob`` (s, s)
    mask probabilities. Unchanged when the mask or the silhouette is (nearly) empty, or when the fit would
    move the depth by more than ``max_change`` of it (a wrong rotation or a mask of something else)."""
    s = prob.shape[0]
    a_p, m_p = _area_centroid(np.asarray(prob, np.float64))
    T = np.array(T_m2c, dtype=np.float64)
    if a_p < min_area or T[2, 3] <= 0:
        return T
    z0 = T[2, 3]
    K_inv = np.linalg.inv(K_grid)
    Kss = supersample_K(K_grid, supersample)
    for _ in range(iterations):
        sil = caster.silhouette(T, Kss, s * supersample, s * supersample)
        a_r, m_r = _area_centroid(box_down(sil.astype(np.float64), supersample))
        if a_r < min_area:
            return np.array(T_m2c, dtype=np.float64)
        t = T[:3, 3]
        o = K_grid @ t
        o = o[:2] / o[2]
        z_new = t[2] * np.sqrt(a_r / a_p)
        # the silhouette scales about the projected centre by z / z_new
        o_new = m_p - (m_r - o) * (t[2] / z_new)
        T[:3, 3] = z_new * (K_inv @ np.array([o_new[0], o_new[1], 1.0]))
    if abs(T[2, 3] / z0 - 1.0) > max_change:
        return np.array(T_m2c, dtype=np.float64)
    return T
