"""Sim-to-real augmentation of crop batches, deterministic given a torch.Generator.

Background replacement (where the crop's foreground mask is known), colour jitter
(brightness, contrast, saturation, hue), Gaussian blur and sensor noise, all in
plain torch (+ kornia's per-sample Gaussian blur) so that every random number
comes from the caller's generator (kornia.augmentation draws from the global RNG).
Backgrounds: random crops of images from a folder (e.g. the render recipes' image
folders or HDRIs saved as PNG/JPG), else procedural colour gradients + noise.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..data.io import DataError, read_rgb
from .config import AugmentConfig

_IMG_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def load_backgrounds(folder: str | Path, max_images: int = 200, size: int = 256) -> torch.Tensor:
    """Images of a folder (sorted, at most ``max_images``) resized to size x size: (N, 3, size, size) in [0, 1]."""
    import cv2

    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: background folder not found")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in _IMG_EXTS)[:max_images]
    if not files:
        raise DataError(f"{folder}: no background images ({', '.join(sorted(_IMG_EXTS))})")
    imgs = [cv2.resize(read_rgb(p), (size, size), interpolation=cv2.INTER_AREA) for p in files]
    return torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0


def procedural_backgrounds(n: int, size: int, gen: torch.Generator) -> torch.Tensor:
    """(n, 3, size, size) random smooth colour fields plus fine noise: cheap clutter."""
    coarse = torch.rand(n, 3, 4, 4, generator=gen)
    mid = torch.rand(n, 3, 12, 12, generator=gen)
    img = F.interpolate(coarse, size=size, mode="bicubic", align_corners=False) * 0.7 \
        + F.interpolate(mid, size=size, mode="bilinear", align_corners=False) * 0.3
    img = img + 0.05 * torch.randn(n, 3, size, size, generator=gen)
    return img.clamp(0, 1)


def _rand(n: int, lo: float, hi: float, gen: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen)


def _gray(x: torch.Tensor) -> torch.Tensor:
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)


def _hue_rotate(x: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate hue by ``angle`` (B,) radians in YIQ space."""
    to_yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
    from_yiq = torch.linalg.inv(to_yiq)
    c, s = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(len(angle), 3, 3)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = c, -s, s, c
    M = from_yiq @ rot @ to_yiq  # (B, 3, 3)
    return torch.einsum("bij,bjhw->bihw", M, x)


def paste_distractors(x: torch.Tensor, fg: torch.Tensor, use: torch.Tensor, scale: tuple[float, float],
                      gen: torch.Generator) -> torch.Tensor:
    """Composite another sample's object (batch rolled by a random shift), scaled and moved off the crop's
    centre, *behind* the target: x (B, 3, S, S), fg (B, S, S) bool, use (B,) bool -> (B, 3, S, S).

    Behind only, so the target's mask and coordinate labels stay exact."""
    B = x.shape[0]
    if B < 2 or not bool(use.any()):
        return x
    src = torch.roll(torch.arange(B), int(torch.randint(1, B, (1,), generator=gen)))
    s = _rand(B, *scale, gen)
    ang = _rand(B, 0, 2 * math.pi, gen)
    r = _rand(B, 0.5, 1.0, gen)  # sprite centre 25-50 % of the crop width from its centre
    cx, cy = r * torch.cos(ang), r * torch.sin(ang)
    theta = torch.zeros(B, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = 1 / s
    theta[:, 0, 2], theta[:, 1, 2] = -cx / s, -cy / s
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    sprite = torch.cat([x[src], fg[src].unsqueeze(1).to(x.dtype)], 1)
    warped = F.grid_sample(sprite, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    alpha = warped[:, 3:] * (1 - fg.unsqueeze(1).to(x.dtype)) * use.view(B, 1, 1, 1).to(x.dtype)
    return x * (1 - alpha) + warped[:, :3] * alpha


class Augmenter:
    """Built from an AugmentConfig; call on (B, 3, S, S) float images in [0, 1]."""

    def __init__(self, cfg: AugmentConfig):
        self.cfg = cfg
        self.backgrounds = load_backgrounds(cfg.background_dir) if cfg.background_dir else None

    def background(self, n: int, size: int, gen: torch.Generator) -> torch.Tensor:
        """(n, 3, size, size) backgrounds: random crops of the folder's images, else procedural."""
        if self.backgrounds is None:
            return procedural_backgrounds(n, size, gen)
        bank = self.backgrounds
        idx = torch.randint(len(bank), (n,), generator=gen)
        H = bank.shape[-1]
        out = []
        for i in idx.tolist():
            s = int(torch.randint(max(size // 2, 8), H + 1, (1,), generator=gen))
            y, x = [int(torch.randint(0, H - s + 1, (1,), generator=gen)) for _ in range(2)]
            out.append(F.interpolate(bank[i:i + 1, :, y:y + s, x:x + s], size=size, mode="bilinear",
                                     align_corners=False))
        return torch.cat(out)

    def __call__(self, rgb: torch.Tensor, fg: torch.Tensor | None, gen: torch.Generator) -> torch.Tensor:
        """rgb (B, 3, S, S) in [0, 1]; fg (B, S, S) bool or None -> augmented (B, 3, S, S)."""
        cfg = self.cfg
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected (B, 3, S, S) images, got {tuple(rgb.shape)}")
        if not cfg.enabled:
            return rgb
        B, _, S, _ = rgb.shape
        x = rgb
        if fg is not None and cfg.p_background > 0:
            bg = self.background(B, S, gen)
            use = (torch.rand(B, generator=gen) < cfg.p_background).view(B, 1, 1, 1)
            keep = fg.unsqueeze(1).to(x.dtype)
            x = torch.where(use, keep * x + (1 - keep) * bg, x)
            if cfg.p_distractor > 0:
                x = paste_distractors(x, fg, torch.rand(B, generator=gen) < cfg.p_distractor,
                                      cfg.distractor_scale, gen)
        # colour jitter (order fixed; magnitudes per sample)
        x = x * _rand(B, 1 - cfg.brightness, 1 + cfg.brightness, gen).view(B, 1, 1, 1)
        m = _gray(x).mean((2, 3), keepdim=True)
        x = (x - m) * _rand(B, 1 - cfg.contrast, 1 + cfg.contrast, gen).view(B, 1, 1, 1) + m
        g = _gray(x)
        x = (x - g) * _rand(B, 1 - cfg.saturation, 1 + cfg.saturation, gen).view(B, 1, 1, 1) + g
        if cfg.hue > 0:
            x = _hue_rotate(x, _rand(B, -cfg.hue, cfg.hue, gen) * 2 * math.pi)
        x = x.clamp(0, 1)
        if cfg.p_blur > 0:
            sel = torch.rand(B, generator=gen) < cfg.p_blur
            if sel.any():
                import kornia

                sig = _rand(int(sel.sum()), *cfg.blur_sigma, gen)
                k = 2 * int(math.ceil(2 * cfg.blur_sigma[1])) + 1
                x = x.clone()
                x[sel] = kornia.filters.gaussian_blur2d(x[sel], (k, k), torch.stack([sig, sig], -1))
        if cfg.noise_std > 0:
            std = _rand(B, 0, cfg.noise_std, gen).view(B, 1, 1, 1)
            x = x + std * torch.randn(x.shape, generator=gen)
        return x.clamp(0, 1)
