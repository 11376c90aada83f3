"""Pose overlays: model silhouette outlines of estimated (red) and GT (green) poses."""
from __future__ import annotations


import cv2
import numpy as np

from ..geometry.raycast import MeshRaycaster

GREEN = (0, 220, 0)
RED = (235, 30, 30)
BLUE = (40, 90, 255)


def draw_outline(img: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], thickness: int = 1) -> np.ndarray:
    """Draw the contour of a boolean mask onto an RGB uint8 image (in place, returned)."""
    cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, cnts, -1, color, thickness, lineType=cv2.LINE_AA)
    return img


def pose_overlay(rgb: np.ndarray, cam_K: np.ndarray, items: list[tuple[MeshRaycaster, np.ndarray, tuple]],
                 thickness: int = 2) -> np.ndarray:
    """Outlines for each (caster, T_m2c, colour) on a copy of the image."""
    out = np.ascontiguousarray(rgb[..., :3]).copy()
    H, W = out.shape[:2]
    for caster, T, col in items:
        gb = caster.render(T, cam_K, H, W, with_color=False)
        draw_outline(out, gb.hit, col, thickness)
    return out


def tile(images: list[np.ndarray], cols: int, pad: int = 2) -> np.ndarray:
    """Grid of equally sized RGB images."""
    if not images:
        raise ValueError("tile: no images")
    h, w = images[0].shape[:2]
    rows = (len(images) + cols - 1) // cols
    sheet = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 255, np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        sheet[pad + r * (h + pad): pad + r * (h + pad) + h, pad + c * (w + pad): pad + c * (w + pad) + w] = im[..., :3]
    return sheet
