"""Rays from embree G-buffers and rendering of a field along them.

A :class:`RayBatch` holds model-frame rays (mm, unit camera-z directions) and the
CAD hit at the pose they were cast with; :func:`render_rays` samples them with the
shell sampler (or densely) and composites the chosen branch of the field.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace

import numpy as np
import torch

from ..geometry.camera import pixel_rays
from ..geometry.raycast import GBuffer, MeshRaycaster
from ..runinfo import autocast_ctx, bf16_fast, resolve_bf16  # noqa: F401 (this module's API)
from .field import TextureField
from .sampler import SamplerConfig, dense_samples, shell_samples
from .volume import Composite, composite


@dataclass
class RayBatch:
    """o_m, d_m (R, 3) float32 model mm; t_hit (R,) CAD depth (0 where ~hit); hit (R,) bool;
    n_m (R, 3) the unit normal of the hit triangle (zeros where ~hit; None if not cast with it):
    pose refinement moves a hit along that triangle's plane (:func:`texpose.texture.poses.moved_rays`)."""

    o_m: torch.Tensor
    d_m: torch.Tensor
    t_hit: torch.Tensor
    hit: torch.Tensor
    n_m: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.o_m.shape[0]

    def _map(self, fn) -> "RayBatch":
        return RayBatch(fn(self.o_m), fn(self.d_m), fn(self.t_hit), fn(self.hit),
                        None if self.n_m is None else fn(self.n_m))

    def to(self, device) -> "RayBatch":
        return self._map(lambda x: x.to(device))

    def __getitem__(self, idx) -> "RayBatch":
        return self._map(lambda x: x[idx])

    @staticmethod
    def cat(batches: list["RayBatch"]) -> "RayBatch":
        n = [b.n_m for b in batches]
        return RayBatch(*(torch.cat([getattr(b, k) for b in batches]) for k in ("o_m", "d_m", "t_hit", "hit")),
                        None if any(x is None for x in n) else torch.cat(n))


def rays_from_gbuffer(gb: GBuffer, T_m2c: np.ndarray, cam_K: np.ndarray, mesh=None) -> RayBatch:
    """Rays through every pixel centre of a G-buffer (H, W), row-major; with ``mesh`` also the
    normals of the hit triangles (``n_m``)."""
    H, W = gb.hit.shape
    o, d = pixel_rays(cam_K, H, W, T_m2c)
    n = None
    if mesh is not None:
        n = np.zeros((H * W, 3))
        hit = gb.hit.reshape(-1)
        n[hit] = mesh.face_normals[gb.face.reshape(-1)[hit]]
        n = torch.from_numpy(n).float()
    return RayBatch(torch.from_numpy(o).float(), torch.from_numpy(d).float(),
                    torch.from_numpy(gb.depth.reshape(-1)).float(), torch.from_numpy(gb.hit.reshape(-1)), n)


def cast(caster: MeshRaycaster, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
         with_color: bool = True) -> tuple[RayBatch, GBuffer]:
    """Ray cast the CAD at T_m2c and return the rays with their hits and the G-buffer."""
    gb = caster.render(T_m2c, cam_K, height, width, with_color=with_color)
    return rays_from_gbuffer(gb, T_m2c, cam_K), gb


@dataclass
class RenderOut:
    """full: static + transient composite (texture mode) or the branch composite;
    static: static-only composite (texture/static mode); sigma_t: transient density (R, S)."""

    full: Composite
    static: Composite | None = None
    sigma_t: torch.Tensor | None = None


def sample_rays(field: TextureField, rays: RayBatch, sampler: SamplerConfig,
                generator: torch.Generator | None = None, dense: int = 0):
    """-> x_f (R, S, 3) field units, view dirs (R, S, 3) unit, t (R, S) mm, delta (R, S) field units."""
    lo, hi = field.frame.box_mm(sampler.box_scale)
    lo = torch.tensor(lo, dtype=rays.o_m.dtype, device=rays.o_m.device)
    hi = torch.tensor(hi, dtype=rays.o_m.dtype, device=rays.o_m.device)
    if dense > 0:
        t, dt = dense_samples(rays.o_m, rays.d_m, lo, hi, dense, generator)
    else:
        t, dt = shell_samples(rays.o_m, rays.d_m, rays.t_hit, rays.hit, lo, hi, sampler,
                              field.frame.radius_mm, generator)
    dn = rays.d_m.norm(dim=-1, keepdim=True)
    x_m = rays.o_m[:, None] + t[..., None] * rays.d_m[:, None]
    x_f = field.frame.to_field(x_m)
    delta = field.frame.length_to_field(dt * dn)
    dirs = (rays.d_m / dn)[:, None].expand_as(x_m)
    return x_f, dirs, t, delta


def render_rays(field: TextureField, rays: RayBatch, mode: str, sampler: SamplerConfig,
                light: torch.Tensor | None = None, transient: torch.Tensor | None = None,
                generator: torch.Generator | None = None, dense: int = 0,
                bf16: bool = False, skip_alpha: float = 1e-4, unpremultiply_hits: bool = True) -> RenderOut:
    """Render rays with the field.

    mode 'pretrain' (geometry + throw-away head), 'static' (static head with ``light``
    (R, Dl) or (Dl,)), or 'texture' (static + transient, per-ray codes ``light`` and
    ``transient`` (R, D)). ``dense`` > 0 uses that many stratified samples through
    the box instead of the shell sampler (reference). With frozen geometry, the static
    head is queried only at samples whose static alpha exceeds ``skip_alpha`` (0: all).

    ``unpremultiply_hits`` (static/texture modes): on rays that hit the CAD the colour is
    divided by the ray's opacity, i.e. the weighted mean colour along the ray. The CAD
    says the surface is there; where a short pretraining left the frozen density thin
    (LM-O can, handle: 4 % of CAD-hit pixels below 0.5 opacity after 500 steps) the
    black background would otherwise darken the render and the head could not make up
    for it. Where the density is opaque (the usual case) nothing changes.
    """
    x_f, dirs, t, delta = sample_rays(field, rays, sampler, generator, dense)
    R, S = t.shape
    xf, df = x_f.reshape(-1, 3), dirs.reshape(-1, 3)
    geo_frozen = not any(p.requires_grad for p in field.geometry.parameters())
    dev = x_f.device
    with autocast_ctx(dev, bf16):
        with torch.no_grad() if geo_frozen else contextlib.nullcontext():
            sigma, feat, enc = field.geometry_at(xf)
        if geo_frozen and xf.requires_grad:  # rays of refined poses: the texture's PE(x) carries their gradient
            enc = field.pe_x(xf)
        sigma = sigma.float().reshape(R, S)
        if mode == "pretrain":
            rgb = field.pretrain_rgb(feat, df).float().reshape(R, S, 3)
            return RenderOut(composite(sigma, rgb, delta, t))
        if light is None:
            light = field.lighting_code(None)
        rep = (lambda c: c if c.dim() == 1 else c.repeat_interleave(S, 0))
        surf = field.cfg.static_colour == "surface"
        fill = None  # colour of CAD-hit rays where the frozen density has a hole (surface mode)
        skip = geo_frozen and skip_alpha > 0
        if skip or surf:
            # static colour only counts where the (frozen) static density is: the
            # weight of sample k is T_k * alpha_k, so samples with alpha_k <= skip_alpha
            # change a ray's colour by at most skip_alpha each; skip their texture queries
            act = ((1.0 - torch.exp(-sigma * delta)) > skip_alpha) if skip else torch.ones_like(sigma, dtype=torch.bool)
            if surf:  # CAD-hit rays take one colour, at their hit point (below)
                act &= ~rays.hit[:, None]
            ia = act.reshape(-1).nonzero()[:, 0]
            la = light if light.dim() == 1 else light[ia // S]  # per-ray code of each active sample
            rgb_a = field.static_rgb(feat[ia], xf[ia], enc[ia], df[ia], la).float()
            rgb_s = torch.zeros((R * S, 3), dtype=rgb_a.dtype, device=dev).index_copy(0, ia, rgb_a)
            rgb_s = rgb_s.reshape(R, S, 3)
            if surf:
                ih = rays.hit.nonzero()[:, 0]
                xh = field.frame.to_field(rays.o_m[ih] + rays.t_hit[ih, None] * rays.d_m[ih])
                with torch.no_grad() if geo_frozen else contextlib.nullcontext():
                    _, feat_h, enc_h = field.geometry_at(xh)
                if geo_frozen and xh.requires_grad:
                    enc_h = field.pe_x(xh)
                dh = rays.d_m[ih] / rays.d_m[ih].norm(dim=-1, keepdim=True)
                rgb_h = field.static_rgb(feat_h, xh, enc_h, dh, light if light.dim() == 1 else light[ih]).float()
                rgb_s = rgb_s.index_copy(0, ih, rgb_h[:, None].expand(-1, S, -1).to(rgb_s.dtype))
                fill = torch.zeros((R, 3), dtype=rgb_s.dtype, device=dev).index_copy(0, ih, rgb_h.to(rgb_s.dtype))
        else:
            rgb_s = field.static_rgb(feat, xf, enc, df, rep(light)).float().reshape(R, S, 3)
        stat = composite(sigma, rgb_s, delta, t)
        if unpremultiply_hits:
            stat = _unpremultiply(stat, rays.hit, fill)
        if mode == "static":
            return RenderOut(stat, stat)
        if mode != "texture":
            raise ValueError(f"unknown render mode {mode!r}")
        if transient is None:
            raise ValueError("texture mode needs per-ray transient codes")
        rgb_t, sig_t, beta_t = field.transient_out(feat, rep(transient))
        rgb_t = rgb_t.float().reshape(R, S, 3)
        sig_t, beta_t = sig_t.float().reshape(R, S), beta_t.float().reshape(R, S)
    full = composite(sigma, rgb_s, delta, t, sig_t, rgb_t, beta_t, field.cfg.beta_min)
    if unpremultiply_hits:
        full = _unpremultiply(full, rays.hit, fill)
    return RenderOut(full, stat, sig_t)


def _unpremultiply(c: Composite, hit: torch.Tensor, fill: torch.Tensor | None = None, eps: float = 1e-3
                   ) -> Composite:
    """rgb / opacity on rays with ``hit`` (the composite colour is <= opacity, so <= 1). Opacity
    below ``eps`` is topped up to ``eps`` with the colour ``fill`` (R, 3) first (0 if None), so a
    hole in the density shows ``fill`` instead of a blend towards black."""
    op = c.opacity[:, None]
    col = c.rgb if fill is None else c.rgb + (eps - op).clamp_min(0.0) * fill
    rgb = torch.where(hit[:, None], col / op.clamp_min(eps), c.rgb)
    return replace(c, rgb=rgb)


@torch.no_grad()
def render_rays_chunked(field: TextureField, rays: RayBatch, mode: str, sampler: SamplerConfig,
                        light: torch.Tensor | None = None, chunk: int = 16384, dense: int = 0,
                        bf16: bool = False) -> Composite:
    """Evaluation rendering in chunks (no gradients, midpoint samples)."""
    outs = []
    for i in range(0, len(rays), chunk):
        r = render_rays(field, rays[i:i + chunk], mode, sampler, light=light, dense=dense, bf16=bf16)
        outs.append(r.full)
    if not outs:
        z = torch.zeros(0)
        return Composite(torch.zeros(0, 3), z, z, None, torch.zeros(0, 1))
    return Composite(torch.cat([o.rgb for o in outs]), torch.cat([o.opacity for o in outs]),
                     torch.cat([o.depth for o in outs]), None, torch.zeros(0, 1))
