"""Adapters from a texture field's (points, view directions) query to the
:class:`~texpose.bake.bake.RadianceQuery` the baker calls with (points, normals).

A field such as ``TextureField.query_static(points_m, view_dirs_m)`` takes view
directions *from the camera towards the point* (model frame).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..geometry.conventions import invert_T
from .views import ViewCoverage

ViewQuery = Callable[[np.ndarray, np.ndarray], np.ndarray]


class NormalViewQuery:
    """Look at each point head-on: view direction = -normal."""

    def __init__(self, fn: ViewQuery):
        self.fn = fn

    def __call__(self, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(points_m, -np.asarray(normals_m)), np.float32)


class ViewAveragedQuery:
    """Mean colour over the training views that saw each point (directions from
    those cameras), at most ``max_views`` per point in view order; points no view
    saw are looked at along -normal. Costs up to ``max_views`` queries per point."""

    def __init__(self, fn: ViewQuery, coverage: ViewCoverage, max_views: int = 4):
        self.fn, self.coverage, self.max_views = fn, coverage, int(max_views)
        self._centres = [invert_T(v.T_m2c)[:3, 3] for v in coverage.views]  # camera centres, model frame

    def __call__(self, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
        p, n = np.asarray(points_m, np.float64), np.asarray(normals_m, np.float64)
        acc = np.zeros((len(p), 3))
        cnt = np.zeros(len(p), np.int64)
        for k, c in enumerate(self._centres):
            todo = np.flatnonzero(cnt < self.max_views)
            if len(todo) == 0:
                break
            seen = todo[self.coverage.seen_by(k, p[todo], n[todo])]
            if len(seen) == 0:
                continue
            d = p[seen] - c
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            acc[seen] += np.asarray(self.fn(p[seen], d), np.float64)
            cnt[seen] += 1
        none = cnt == 0
        if none.any():
            acc[none] = np.asarray(self.fn(p[none], -n[none]), np.float64)
            cnt[none] = 1
        return (acc / cnt[:, None]).astype(np.float32)
