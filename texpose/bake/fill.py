"""Seam and gutter filling of a baked atlas: nearest-texel copy in a band around
the charts (bilinear lookups and mip-maps near seams then read chart colours),
push-pull (pyramid averaging) for the rest, so no texel is left black."""
from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage


def nearest_fill(image: np.ndarray, mask: np.ndarray, band_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Copy the nearest chart texel into empty texels within ``band_px`` of a chart.

    image (H, W, C) float; mask (H, W) bool (True = valid). Returns the filled image
    and the new valid mask.
    """
    if mask.all() or not mask.any():
        return image.copy(), mask.copy()
    dist, (ii, jj) = ndimage.distance_transform_edt(~mask, return_indices=True)
    band = (~mask) & (dist <= band_px)
    out = image.copy()
    out[band] = image[ii[band], jj[band]]
    return out, mask | band


def push_pull(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Fill every invalid texel from a pyramid of valid-weighted means.

    image (H, W, C) float; mask (H, W) bool. Valid texels are unchanged.
    """
    if not mask.any():
        raise ValueError("push_pull: no valid texel to fill from")
    w = mask.astype(np.float32)
    levels = [(image.astype(np.float32) * w[..., None], w)]
    while max(levels[-1][1].shape) > 1:
        c, wt = levels[-1]
        h, wd = wt.shape
        size = (max(wd // 2, 1), max(h // 2, 1))
        # INTER_AREA averages; the sums are divided out on the way back up
        levels.append((cv2.resize(c, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1),
                       cv2.resize(wt, size, interpolation=cv2.INTER_AREA)))
    c, wt = levels[-1]
    cur = c / np.maximum(wt, 1e-12)[..., None]
    for c, wt in reversed(levels[:-1]):
        h, wd = wt.shape
        up = cv2.resize(cur, (wd, h), interpolation=cv2.INTER_LINEAR).reshape(h, wd, -1)
        mean = c / np.maximum(wt, 1e-12)[..., None]
        a = np.clip(wt, 0.0, 1.0)[..., None]  # partly covered coarse texels blend with the coarser level
        cur = a * mean + (1.0 - a) * up
    out = image.astype(np.float32).copy()
    out[~mask] = cur[~mask]
    return out


def fill_atlas(image: np.ndarray, mask: np.ndarray, band_px: float) -> np.ndarray:
    """Nearest-texel copy within ``band_px`` of the charts, push-pull beyond."""
    img, valid = nearest_fill(image, mask, band_px)
    if valid.all():
        return img
    return push_pull(img, valid)
