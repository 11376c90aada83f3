"""The neural field's own coordinate frame (the one place where it is defined).

Everything outside ``texpose.texture`` works in the CAD model frame in millimetres.
Inside the field, coordinates are the model frame *centred at the middle of the
model's bounding box and divided by half its diagonal*: the whole CAD model lies in
the unit ball and positional encodings see values in [-1, 1]. The map is a
translation plus an isotropic scale, so directions are unchanged and lengths scale
by ``1 / radius_mm``. Convert with :meth:`FieldFrame.to_field` /
:meth:`FieldFrame.to_model` at the boundary, never by hand.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class FieldFrame:
    """Model mm <-> field units: ``x_f = (x_m - center_mm) / radius_mm``."""

    center_mm: tuple[float, float, float]
    radius_mm: float
    half_extent_mm: tuple[float, float, float] | None = None  # model box, for ray bounds

    def box_mm(self, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Model box (lo, hi) in mm, enlarged ``scale`` times about its centre."""
        c = np.asarray(self.center_mm)
        h = np.asarray(self.half_extent_mm) if self.half_extent_mm is not None else np.full(3, self.radius_mm)
        return c - scale * h, c + scale * h

    @staticmethod
    def from_bbox(bbox_min: np.ndarray, bbox_max: np.ndarray) -> "FieldFrame":
        lo, hi = np.asarray(bbox_min, np.float64), np.asarray(bbox_max, np.float64)
        r = float(np.linalg.norm(hi - lo) / 2.0)
        if not r > 0:
            raise ValueError(f"degenerate model box {lo} .. {hi}")
        return FieldFrame(tuple(float(x) for x in (lo + hi) / 2.0), r,
                          tuple(float(x) for x in (hi - lo) / 2.0))

    @staticmethod
    def from_mesh(mesh) -> "FieldFrame":
        return FieldFrame.from_bbox(mesh.bbox_min, mesh.bbox_max)

    def to_field(self, x_m):
        """Points (..., 3) model mm -> field units (numpy or torch, same type back)."""
        c = self._c(x_m)
        return (x_m - c) / self.radius_mm

    def to_model(self, x_f):
        """Points (..., 3) field units -> model mm."""
        return x_f * self.radius_mm + self._c(x_f)

    def length_to_field(self, l_mm):
        return l_mm / self.radius_mm

    def length_to_model(self, l_f):
        return l_f * self.radius_mm

    def _c(self, like):
        if isinstance(like, torch.Tensor):
            return torch.tensor(self.center_mm, dtype=like.dtype, device=like.device)
        return np.asarray(self.center_mm, dtype=np.float64)
