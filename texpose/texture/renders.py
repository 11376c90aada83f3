"""Renders of a learned field at any pose, and comparison grids.

:func:`render_view` casts the CAD once at the pose (embree), then renders the static
branch with the shell sampler: static colour (on black), opacity (mask) and depth (mm),
for a full image or a :class:`~texpose.geometry.camera.ZoomCrop` of it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..data.io import write_image
from ..geometry.camera import ZoomCrop
from ..geometry.raycast import MeshRaycaster
from .field import TextureField
from .rays import RayBatch, render_rays_chunked, rays_from_gbuffer
from .sampler import SamplerConfig


@dataclass
class FieldRender:
    """rgb (H, W, 3) float32 [0, 1] (un-premultiplied on CAD hits, on black elsewhere); mask (H, W)
    float32 opacity; depth (H, W) mm (0 outside);
    cad_hit (H, W) bool: CAD silhouette at the pose; cad_rgb (H, W, 3): CAD colours."""

    rgb: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    cad_hit: np.ndarray
    cad_rgb: np.ndarray


@torch.no_grad()
def render_view(field: TextureField, caster: MeshRaycaster, T_m2c: np.ndarray, cam_K: np.ndarray,
                height: int, width: int, crop: ZoomCrop | None = None, lighting: str | int | None = None,
                sampler: SamplerConfig | None = None, bf16: bool = False) -> FieldRender:
    """Static colour, mask and depth of the field at T_m2c (full image, or ``crop`` of it)."""
    sampler = sampler or SamplerConfig()
    K = crop.K(cam_K) if crop is not None else np.asarray(cam_K, np.float64)
    H, W = (crop.out_size, crop.out_size) if crop is not None else (height, width)
    gb = caster.render(T_m2c, K, H, W, with_color=True)
    rgb = np.zeros((H, W, 3), np.float32)
    mask = np.zeros((H, W), np.float32)
    depth = np.zeros((H, W), np.float32)
    win = caster.pixel_window(T_m2c, K, H, W, margin=4)
    if win is not None:
        u0, v0, u1, v1 = win
        rays = rays_from_gbuffer(gb, T_m2c, K)
        idx = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None]).reshape(-1)
        dev = next(field.parameters()).device
        sub = rays[torch.from_numpy(idx)].to(dev)
        light = field.lighting_code(lighting)
        out = render_rays_chunked(field, sub, "static", sampler, light=light, bf16=bf16)
        rgb.reshape(-1, 3)[idx] = out.rgb.float().cpu().numpy()
        mask.reshape(-1)[idx] = out.opacity.float().cpu().numpy()
        d = out.depth.float().cpu().numpy()
        depth.reshape(-1)[idx] = np.where(out.opacity.cpu().numpy() > 0.5, d, 0.0)
    return FieldRender(rgb, mask, depth, gb.hit, gb.color)


def field_radiance(field: TextureField, radiance: str = "render", lighting: str | int | None = None):
    """The (points_m, view_dirs_m) -> RGB query of a field that a bake reads: ``render``, the static
    branch volume-rendered along the view ray through each surface point (what the field's images
    show, :func:`surface_radiance`); ``point``, the static head at the point only."""
    if radiance == "render":
        return lambda p, d: surface_radiance(field, p, d, lighting=lighting)
    if radiance == "point":
        return lambda p, d: field.query_static(p, d, lighting=lighting)
    raise ValueError(f"radiance must be 'render' or 'point', got {radiance!r}")


@torch.no_grad()
def surface_radiance(field: TextureField, points_m: np.ndarray, view_dirs_m: np.ndarray,
                     lighting: str | int | None = None, sampler: SamplerConfig | None = None,
                     chunk: int = 65536) -> np.ndarray:
    """What the field's own renders show at CAD surface points: the static branch
    volume-rendered along a ray through each point (shell around it, as
    :func:`render_view`; CAD-hit rays are un-premultiplied by their opacity).

    The point query :meth:`TextureField.query_static` reads the head at the surface
    point only; the renders the field was trained with integrate the shell, whose colour
    varies along depth, so baking from renders matches them (and the photos) better.
    points_m (N, 3) mm on the CAD surface; view_dirs_m (N, 3) from the camera towards
    the point. -> (N, 3) float32 RGB in [0, 1].
    """
    if field.cfg.static_colour == "surface":  # the renders show the head at the hit point itself
        return field.query_static(points_m, view_dirs_m, lighting=lighting, chunk=chunk)
    sampler = sampler or SamplerConfig()
    p = torch.as_tensor(np.asarray(points_m), dtype=torch.float32)
    d = torch.as_tensor(np.asarray(view_dirs_m), dtype=torch.float32)
    if p.shape != d.shape or p.dim() != 2 or p.shape[1] != 3:
        raise ValueError(f"points_m and view_dirs_m must both be (N, 3), got {tuple(p.shape)} and {tuple(d.shape)}")
    d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    # start the ray just before the shell so no other part of the surface gets in front
    t0 = 1.5 * sampler.shell_eps * field.frame.radius_mm
    rays = RayBatch(p - t0 * d, d, torch.full((len(p),), t0), torch.ones(len(p), dtype=torch.bool))
    dev = next(field.parameters()).device
    was_training = field.training
    field.eval()
    out = render_rays_chunked(field, rays.to(dev), "static", sampler, light=field.lighting_code(lighting),
                              chunk=chunk)
    field.train(was_training)
    return out.rgb.float().clamp(0, 1).cpu().numpy().astype(np.float32)


def image_grid(rows: list[list[np.ndarray]], pad: int = 2) -> np.ndarray:
    """Tile equally sized float [0, 1] or uint8 RGB images into one uint8 image."""
    def u8(a):
        a = np.asarray(a)
        if a.ndim == 2:
            a = np.repeat(a[..., None], 3, -1)
        return a if a.dtype == np.uint8 else (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)

    rows = [[u8(a) for a in r] for r in rows]
    h, w = rows[0][0].shape[:2]
    ncol = max(len(r) for r in rows)
    out = np.full((len(rows) * (h + pad) + pad, ncol * (w + pad) + pad, 3), 255, np.uint8)
    for i, r in enumerate(rows):
        for j, a in enumerate(r):
            out[pad + i * (h + pad):pad + i * (h + pad) + h, pad + j * (w + pad):pad + j * (w + pad) + w] = a
    return out


def write_comparison_grid(path: str | Path, field: TextureField, caster: MeshRaycaster, views: list,
                          lighting: str | int | None = None, max_views: int = 4) -> np.ndarray:
    """Grid with one row per view: real crop | CAD colours | learned texture.

    ``views``: objects with ``rgb`` (crop float), ``crop``, ``cam_K``, ``T_m2c``
    (e.g. :class:`texpose.texture.data.TrainView`)."""
    rows = []
    for v in views[:max_views]:
        r = render_view(field, caster, v.T_m2c, v.cam_K, 0, 0, crop=v.crop, lighting=lighting)
        cad = np.where(r.cad_hit[..., None], r.cad_rgb, 0)
        rows.append([v.rgb, cad, r.rgb])
    grid = image_grid(rows)
    write_image(path, grid)
    return grid


__all__ = ["FieldRender", "render_view", "surface_radiance", "image_grid", "write_comparison_grid", "RayBatch"]
