"""Zoomed crops and their exact labels.

A training or test sample is a square crop around a 2D box (``crop_from_bbox``,
side ``pad_scale`` x the larger box side) resampled to S x S; the network's maps
live on the S/2 x S/2 grid of the *same* square, so both grids have exact
intrinsics (``ZoomCrop.K``) and every output pixel centre has its own ray.
xyz targets are ray cast exactly at those pixel centres (splatting nearest points
biases depth by 1.5-5 %: PnP on such ground-truth maps reached 23 % ADD@0.1d against 100 % with exact
targets), then normalised to NOCS of the model box.

Symmetric objects: the xyz target of a pixel is ambiguous up to the object's
symmetries. As GDR-Net, each sample's GT pose is replaced by the symmetry
equivalent T_gt @ S whose *allocentric* rotation is closest to the identity, and
the model points become S^-1 x (the same surface, the same image); the choice
then depends only on the object's appearance in the crop.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import ZoomCrop, crop_from_bbox
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import egocentric_to_allocentric


@dataclass
class NocsBox:
    """Model box used for NOCS: xyz_nocs = (xyz_m - center) / diag + 0.5."""

    center: np.ndarray
    diag: float

    @classmethod
    def from_bounds(cls, bbox_min, bbox_max) -> "NocsBox":
        lo, hi = np.asarray(bbox_min, float), np.asarray(bbox_max, float)
        return cls((lo + hi) / 2.0, float(np.linalg.norm(hi - lo)))

    def to_nocs(self, xyz_m: np.ndarray) -> np.ndarray:
        return (np.asarray(xyz_m) - self.center) / self.diag + 0.5

    def to_model(self, nocs: np.ndarray) -> np.ndarray:
        return (np.asarray(nocs, dtype=np.float64) - 0.5) * self.diag + self.center


def jitter_bbox(bbox_xywh, rng: np.random.Generator, shift: float = 0.25, scale: float = 0.25) -> np.ndarray:
    """Dynamic zoom-in (GDR-Net): shift the box centre by U(-shift, shift) x (w, h)
    and scale its size by 1 + U(-scale, scale). Returns [x, y, w, h] floats."""
    x, y, w, h = [float(a) for a in bbox_xywh]
    cx, cy = x + (w - 1) / 2.0, y + (h - 1) / 2.0
    cx += rng.uniform(-shift, shift) * w
    cy += rng.uniform(-shift, shift) * h
    s = 1.0 + rng.uniform(-scale, scale)
    w2, h2 = w * s, h * s
    return np.array([cx - (w2 - 1) / 2.0, cy - (h2 - 1) / 2.0, w2, h2])


def input_and_output_crops(bbox_xywh, input_size: int, pad_scale: float = 1.5) -> tuple[ZoomCrop, ZoomCrop]:
    """The S x S input crop and the S/2 x S/2 output grid of the same square."""
    c = crop_from_bbox(bbox_xywh, input_size, pad_scale)
    return c, ZoomCrop(c.center, c.scale, input_size // 2)


def closest_symmetry(T_m2c: np.ndarray, syms: np.ndarray | None) -> np.ndarray:
    """The symmetry S (4, 4) among ``syms`` (S, 4, 4) whose allocentric R_gt @ R_S is
    closest to the identity. Identity when ``syms`` is None or just the identity."""
    if syms is None or len(syms) <= 1:
        return np.eye(4)
    R_allo = egocentric_to_allocentric(T_m2c[:3, :3], T_m2c[:3, 3])
    cand = R_allo[None] @ syms[:, :3, :3]
    tr = np.trace(cand, axis1=1, axis2=2)  # trace(R) = 1 + 2 cos(angle to identity)
    return np.asarray(syms[int(np.argmax(tr))])


def symmetric_equivalent(T_m2c: np.ndarray, syms: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(T_m2c @ S, S) with S from :func:`closest_symmetry`. A model point x at T_m2c is
    the point S^-1 x at T_m2c @ S."""
    S = closest_symmetry(T_m2c, syms)
    return T_m2c @ S, S


def xyz_targets(caster: MeshRaycaster, T_m2c: np.ndarray, cam_K: np.ndarray, out_crop: ZoomCrop,
                nocs_box: NocsBox, syms: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact labels on the output grid: full (amodal) mask (s, s) bool and NOCS xyz
    (s, s, 3) float32 (0 outside), symmetry-aware when ``syms`` is given."""
    s = out_crop.out_size
    gb = caster.render(T_m2c, out_crop.K(cam_K), s, s, with_color=False)
    xyz = gb.xyz_m
    if syms is not None and len(syms) > 1:
        S = closest_symmetry(T_m2c, syms)
        S_inv = np.linalg.inv(S)
        xyz = xyz @ S_inv[:3, :3].T + S_inv[:3, 3]
    nocs = np.where(gb.hit[..., None], nocs_box.to_nocs(xyz), 0.0).astype(np.float32)
    return gb.hit, nocs


def warp_mask(mask: np.ndarray, crop: ZoomCrop) -> np.ndarray:
    """A full-image boolean mask resampled (nearest) onto a crop grid."""
    return crop.warp(mask.astype(np.uint8), interpolation=cv2.INTER_NEAREST).astype(bool)


def paste_mask(mask_crop: np.ndarray, crop: ZoomCrop, height: int, width: int) -> np.ndarray:
    """Inverse of :func:`warp_mask`: a crop-grid mask (s, s) back to a full (H, W) image
    (nearest: each image pixel centre looks up the crop pixel it falls into)."""
    A_inv = np.linalg.inv(crop.A)
    out = cv2.warpAffine(mask_crop.astype(np.uint8), A_inv[:2], (width, height), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool)
