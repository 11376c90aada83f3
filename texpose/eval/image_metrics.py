"""Masked image metrics for texture quality: PSNR and SSIM on an object's pixels."""
from __future__ import annotations

import numpy as np
import torch
from kornia.metrics import ssim as kornia_ssim


def masked_psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB) over mask pixels; images (H, W, 3) in [0, 1] or uint8."""
    p, t = _to_float(pred), _to_float(target)
    m = np.asarray(mask, bool)
    if not m.any():
        raise ValueError("masked_psnr: the mask is empty")
    mse = float(np.mean((p[m] - t[m]) ** 2))
    return float(10 * np.log10(1.0 / max(mse, 1e-12)))


def white_balanced(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``pred`` times the per-channel gain that best fits ``target`` over the mask (least
    squares), clipped to [0, 1]: compares colours up to the light's overall tint and level,
    which an albedo (ground truth) and radiance learned under unknown light differ by."""
    p, t = _to_float(pred), _to_float(target)
    m = np.asarray(mask, bool)
    if not m.any():
        raise ValueError("white_balanced: the mask is empty")
    g = (p[m] * t[m]).sum(0) / np.maximum((p[m] ** 2).sum(0), 1e-12)
    return np.clip(p * g, 0.0, 1.0)


def masked_ssim(pred: np.ndarray, target: np.ndarray, mask: np.ndarray, window: int = 11) -> float:
    """Mean SSIM map (kornia, Gaussian window) over mask pixels."""
    p = torch.from_numpy(_to_float(pred)).permute(2, 0, 1)[None]
    t = torch.from_numpy(_to_float(target)).permute(2, 0, 1)[None]
    m = np.asarray(mask, bool)
    if not m.any():
        raise ValueError("masked_ssim: the mask is empty")
    smap = kornia_ssim(p, t, window, max_val=1.0, padding="same")[0].mean(0).numpy()
    return float(smap[m].mean())


def _to_float(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    return a.astype(np.float32)
