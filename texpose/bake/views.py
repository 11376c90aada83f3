"""Training views for baking: which surface points some training image saw
(coverage), and the texel density their pixel footprint calls for."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..geometry.camera import project_model
from ..geometry.conventions import split_T
from ..geometry.mesh import Mesh
from ..geometry.raycast import MeshRaycaster


@dataclass
class TrainingView:
    """One training image's camera: T_m2c (4, 4) mm, cam_K (3, 3), image size, and
    optionally the object's visible mask (H, W) bool (occluders excluded)."""

    T_m2c: np.ndarray
    cam_K: np.ndarray
    height: int
    width: int
    mask: np.ndarray | None = None


class ViewCoverage:
    """Coverage callback: ``cov(points_m, normals_m) -> (N,) bool``, True where a
    point is the first hit of its pixel in some view's G-buffer (depth within
    tolerance), faces that camera (cos > ``min_cos``) and lies inside the view's mask.

    The depth tolerance is ``tol_mm`` plus ``tol_px`` pixel footprints over the
    cosine (a pixel spans more depth at grazing angles).
    """

    def __init__(self, mesh: Mesh, views: Sequence[TrainingView], min_cos: float = 0.1,
                 tol_mm: float = 1.0, tol_px: float = 1.5):
        self.mesh, self.views = mesh, list(views)
        self.min_cos, self.tol_mm, self.tol_px = min_cos, tol_mm, tol_px
        self._caster = MeshRaycaster(mesh)
        self._gb: dict[int, tuple] = {}

    def _gbuffer(self, k: int):
        if k not in self._gb:
            v = self.views[k]
            gb = self._caster.render(v.T_m2c, v.cam_K, v.height, v.width, with_color=False)
            self._gb[k] = (gb.hit if v.mask is None else gb.hit & np.asarray(v.mask, bool), gb.depth)
        return self._gb[k]

    def seen_by(self, k: int, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
        """(N,) bool: seen in view k."""
        v = self.views[k]
        hit, depth = self._gbuffer(k)
        R, t = split_T(v.T_m2c)
        p_c = points_m @ R.T + t
        n_c = normals_m @ R.T
        z = p_c[:, 2]
        cos = -(p_c * n_c).sum(1) / np.maximum(np.linalg.norm(p_c, axis=1), 1e-12)
        ok = (z > 1e-6) & (cos > self.min_cos)
        uv = project_model(points_m[ok], v.T_m2c, v.cam_K)
        u, w = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < v.width) & (w >= 0) & (w < v.height)
        idx = np.flatnonzero(ok)[inside]
        u, w = u[inside], w[inside]
        f = 0.5 * (v.cam_K[0][0] + v.cam_K[1][1])
        tol = self.tol_mm + self.tol_px * z[idx] / f / np.maximum(cos[idx], self.min_cos)
        good = hit[w, u] & (np.abs(depth[w, u] - z[idx]) <= tol)
        out = np.zeros(len(points_m), bool)
        out[idx[good]] = True
        return out

    def __call__(self, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
        seen = np.zeros(len(points_m), bool)
        for k in range(len(self.views)):
            todo = np.flatnonzero(~seen)  # points already seen need no more views
            if len(todo) == 0:
                break
            seen[todo[self.seen_by(k, points_m[todo], normals_m[todo])]] = True
        return seen


def coverage_from_views(mesh: Mesh, views: Sequence[TrainingView], **kw) -> ViewCoverage:
    """The coverage callback of ``views`` (see :class:`ViewCoverage`)."""
    return ViewCoverage(mesh, views, **kw)


def texels_per_mm_from_views(views: Sequence[TrainingView], oversample: float = 1.0) -> float:
    """Texel density matching the training images: 1 / median pixel footprint
    (object-centre depth / focal length, mm per pixel), times ``oversample``."""
    if not views:
        raise ValueError("texels_per_mm_from_views: no views")
    fp = [float(split_T(v.T_m2c)[1][2]) / (0.5 * (v.cam_K[0][0] + v.cam_K[1][1])) for v in views]
    fp = np.asarray([x for x in fp if x > 0])
    if len(fp) == 0:
        raise ValueError("texels_per_mm_from_views: every view has the object behind the camera")
    return float(oversample / np.median(fp))


def resolution_from_views(mesh: Mesh, views: Sequence[TrainingView], oversample: float = 2.0,
                          utilization: float = 0.65, min_res: int = 256, max_res: int = 4096,
                          multiple: int = 128) -> int:
    """Atlas side (texels) that gives the surface ``oversample`` texels per pixel
    footprint of the training images (2: the atlas never limits the detail the
    images hold): sqrt(area * density^2 / utilization), rounded up to ``multiple``, clipped."""
    density = texels_per_mm_from_views(views, oversample)
    side = np.sqrt(float(mesh.trimesh.area) * density ** 2 / utilization)
    side = int(np.ceil(side / multiple) * multiple)
    return int(np.clip(side, min_res, max_res))
