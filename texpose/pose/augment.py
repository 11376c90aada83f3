"""Sim-to-real augmentation of crop batches, deterministic given a torch.Generator.

Background replacement (where the crop's foreground coverage is known), colour
jitter (brightness, contrast, saturation, hue; GDR-Net's multiply, add and linear
contrast), coarse dropout, Gaussian blur and sensor noise, all in plain torch
(+ kornia's per-sample Gaussian blur) so that every random number comes from the
caller's generator (kornia.augmentation draws from the global RNG).
Backgrounds: random windows of photos (a folder, or the real HDR panoramas that
ship with Blender, tone mapped), and/or procedural colour gradients + noise.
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


def tone_map(hdr: np.ndarray) -> np.ndarray:
    """Linear HDR RGB (H, W, 3) -> display RGB in [0, 1]: the 90th percentile of luminance to 0.8,
    highlights clipped, sRGB-like gamma 1 / 2.2 (what an auto-exposed camera would store)."""
    lum = hdr @ np.array([0.2126, 0.7152, 0.0722])
    x = np.clip(hdr * (0.8 / max(float(np.percentile(lum, 90)), 1e-6)), 0.0, 1.0)
    return x ** (1.0 / 2.2)


def load_hdri_backgrounds(max_side: int = 1024) -> torch.Tensor:
    """The real HDR panoramas bundled with Blender (texpose.render.recipes.bundled_hdris), tone
    mapped: (N, 3, H, W) in [0, 1]; an error if bpy's wheel has none."""
    import cv2

    from ..data.io import read_exr
    from ..render.recipes import bundled_hdris

    paths = bundled_hdris()
    if not paths:
        raise DataError("augment.backgrounds=hdri: bpy's bundled HDRIs (datafiles/studiolights/world) not found")
    imgs = []
    for p in paths:
        ch = read_exr(p)
        hdr = ch["RGB"] if "RGB" in ch else np.stack([ch[k] for k in ("R", "G", "B")], -1)
        img = tone_map(np.asarray(hdr, np.float64))
        k = max_side / max(img.shape[:2])
        if k < 1:
            img = cv2.resize(img, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
        imgs.append(torch.from_numpy(np.ascontiguousarray(img, np.float32)).permute(2, 0, 1))
    h = min(i.shape[1] for i in imgs)
    w = min(i.shape[2] for i in imgs)
    return torch.stack([i[:, :h, :w] for i in imgs])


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
    centre, *behind* the target: x (B, 3, S, S), fg (B, S, S) coverage in [0, 1] (or bool), use (B,) bool -> (B, 3, S, S).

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


def coarse_dropout(x: torch.Tensor, use: torch.Tensor, fraction: float, cell: float,
                   gen: torch.Generator) -> torch.Tensor:
    """Set random cells (``cell`` x the crop side, a ``fraction`` of them) of the chosen samples
    (use (B,) bool) to 0, object included (imgaug's CoarseDropout as GDR-Net uses it): x (B, 3, S, S)."""
    B, _, S, _ = x.shape
    n = max(int(round(1.0 / max(cell, 1e-6))), 1)
    drop = (torch.rand(B, 1, n, n, generator=gen) < fraction) & use.view(B, 1, 1, 1)
    keep = 1.0 - F.interpolate(drop.to(x.dtype), size=(S, S), mode="nearest")
    return x * keep


class Augmenter:
    """Built from an AugmentConfig; call on (B, 3, S, S) float images in [0, 1]."""

    def __init__(self, cfg: AugmentConfig, clutter: torch.Tensor | None = None):
        """``clutter`` (N, 3, H, W) in [0, 1]: the photo pool of ``backgrounds="clutter"``
        (texpose.pose.clutter; the caller knows the models)."""
        self.cfg = cfg
        # windows of at most the whole (square, resized) folder photo, or half a panorama's height
        if cfg.background_dir:
            self.photos = load_backgrounds(cfg.background_dir)
            self.max_window = self.photos.shape[-1]
        elif cfg.backgrounds == "clutter":
            if clutter is None:
                raise ValueError("augment.backgrounds=clutter: no clutter images given (train_pose makes them "
                                 "from the dataset's models)")
            # half the image at most: a window then holds a few models at the target's scale
            self.photos, self.max_window = clutter, clutter.shape[-1] // 2
        elif cfg.backgrounds in ("hdri", "mixed"):
            self.photos = load_hdri_backgrounds()
            self.max_window = min(self.photos.shape[-2:]) // 2
        else:
            self.photos = None
        # the share of procedural backgrounds: all without photos, cfg.p_procedural when mixed
        self.p_procedural = (1.0 if self.photos is None else
                             cfg.p_procedural if cfg.backgrounds in ("mixed", "clutter") else 0.0)

    @property
    def backgrounds(self) -> torch.Tensor | None:
        return self.photos

    def _photo_windows(self, n: int, size: int, gen: torch.Generator) -> torch.Tensor:
        """(n, 3, size, size) random square windows of the photos (side from size / 2 to ``max_window``:
        one photo gives many unlike backgrounds), mirrored half the time, area-resampled to ``size``."""
        bank = self.photos
        idx = torch.randint(len(bank), (n,), generator=gen)
        H, W = bank.shape[-2:]
        lo = min(max(size // 2, 8), H, W)
        hi = min(max(self.max_window, lo), H, W)
        out = []
        for i in idx.tolist():
            s = int(torch.randint(lo, hi + 1, (1,), generator=gen))
            y = int(torch.randint(0, H - s + 1, (1,), generator=gen))
            x = int(torch.randint(0, W - s + 1, (1,), generator=gen))
            win = bank[i:i + 1, :, y:y + s, x:x + s]
            if bool(torch.rand(1, generator=gen) < 0.5):
                win = win.flip(-1)
            out.append(F.interpolate(win, size=(size, size), mode="bilinear", align_corners=False,
                                     antialias=s > size))
        return torch.cat(out)

    def background(self, n: int, size: int, gen: torch.Generator) -> torch.Tensor:
        """(n, 3, size, size) backgrounds: photo windows and/or procedural."""
        if self.photos is None:
            return procedural_backgrounds(n, size, gen)
        bg = self._photo_windows(n, size, gen)
        if self.p_procedural > 0:
            proc = procedural_backgrounds(n, size, gen)
            use = (torch.rand(n, generator=gen) < self.p_procedural).view(n, 1, 1, 1)
            bg = torch.where(use, proc, bg)
        return bg

    def __call__(self, rgb: torch.Tensor, fg: torch.Tensor | None, gen: torch.Generator) -> torch.Tensor:
        """rgb (B, 3, S, S) in [0, 1]; fg (B, S, S) coverage: float in [0, 1], bool, or uint8 as a crop
        bank stores it (255 = covered), or None -> augmented (B, 3, S, S)."""
        cfg = self.cfg
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected (B, 3, S, S) images, got {tuple(rgb.shape)}")
        if fg is not None and fg.dtype == torch.uint8:  # a bank's coverage: 0-255, not a 0/1 mask
            fg = fg.to(rgb.dtype) / 255.0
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
        if cfg.p_multiply > 0:
            x = x * self._per_sample_or_channel(B, cfg.p_multiply, 0.5, *cfg.multiply, gen)
        if cfg.p_add > 0:
            x = x + self._per_sample_or_channel(B, cfg.p_add, 1 / 3, -cfg.add, cfg.add, gen, identity=0.0)
        if cfg.p_contrast > 0:
            c = torch.where(torch.rand(B, generator=gen) < cfg.p_contrast, _rand(B, *cfg.contrast_range, gen),
                            torch.ones(B)).view(B, 1, 1, 1)
            m = x.mean((1, 2, 3), keepdim=True)
            x = (x - m) * c + m
        x = x.clamp(0, 1)
        if cfg.p_dropout > 0:
            x = coarse_dropout(x, torch.rand(B, generator=gen) < cfg.p_dropout, cfg.dropout_fraction,
                               cfg.dropout_cell, gen)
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

    @staticmethod
    def _per_sample_or_channel(B: int, p: float, p_channel: float, lo: float, hi: float, gen: torch.Generator,
                               identity: float = 1.0) -> torch.Tensor:
        """(B, 3, 1, 1) factors: with probability ``p`` drawn U(lo, hi), per channel with probability
        ``p_channel``, else one for the three channels; ``identity`` where not drawn."""
        f = _rand(B * 3, lo, hi, gen).view(B, 3)
        one = f[:, :1].expand(B, 3)
        f = torch.where((torch.rand(B, generator=gen) < p_channel).view(B, 1), f, one)
        f = torch.where((torch.rand(B, generator=gen) < p).view(B, 1), f, torch.full_like(f, identity))
        return f.view(B, 3, 1, 1)
