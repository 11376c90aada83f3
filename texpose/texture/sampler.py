"""Ray samplers: the surface-shell sampler (the CPU speed-up) and dense stratified sampling.

Rays are given in the CAD model frame (mm): origin ``o``, direction ``d`` with unit
*camera z* component (as :func:`texpose.geometry.camera.pixel_rays` makes them), so the
ray parameter ``t`` equals camera depth in mm.

Dense sampling (the official code): ``n`` stratified samples per ray between the
near/far bounds of the model box enlarged ``box_scale`` (1.25) times.

Shell sampling (here): the CAD surface is known and the geometry branch is trained to
reproduce it, then frozen. So for each ray, cast once with embree
(:class:`texpose.geometry.raycast.MeshRaycaster`, on the crop or patch intrinsics)
at the *current pose estimate*, and

- rays that hit the CAD at depth ``t_hit``: ``n_shell`` stratified samples in the thin
  shell ``[t_hit - eps, t_hit + eps]`` (``eps`` = ``shell_eps`` field units, i.e.
  fractions of half the box diagonal) plus, optionally, ``n_front`` stratified samples
  between the box entry and the shell (used while pretraining, to teach empty space);
- rays that miss: ``n_shell + n_front`` stratified samples across the enlarged box, so
  silhouettes (opacity) are still rendered;
- rays that miss the box: no contribution (zero-width bins).

Every sample carries its bin width as quadrature step ``delta``: the integral over the
shell is the same midpoint-rule sum dense sampling computes, restricted to where the
frozen density lives. ``tests/texture/test_sampler.py`` checks that colour, opacity
and depth agree with 128-sample dense rendering on a pretrained field.
"""
from __future__ import annotations

import torch

from .config import SamplerConfig


def ray_box(o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor):
    """Slab test. o, d (R, 3) -> t_near (R,), t_far (R,), valid (R,) (t_near clamped >= 0)."""
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    t0, t1 = (lo - o) * inv, (hi - o) * inv
    tn = torch.minimum(t0, t1).amax(-1).clamp_min(0.0)
    tf = torch.maximum(t0, t1).amin(-1)
    return tn, tf, tf > tn


def stratified(t0: torch.Tensor, t1: torch.Tensor, n: int, generator: torch.Generator | None = None):
    """n stratified samples in [t0, t1] per ray: (R,) -> t (R, n), bin width (R, n).

    With a generator the sample is uniform inside its bin, else at the bin centre.
    """
    R = t0.shape[0]
    width = ((t1 - t0) / n).clamp_min(0.0)
    k = torch.arange(n, dtype=t0.dtype, device=t0.device)
    if generator is not None:
        u = torch.rand((R, n), generator=generator, dtype=t0.dtype, device="cpu").to(t0.device)
    else:
        u = torch.full((R, n), 0.5, dtype=t0.dtype, device=t0.device)
    t = t0[:, None] + (k[None] + u) * width[:, None]
    return t, width[:, None].expand(R, n).contiguous()


def dense_samples(o, d, lo, hi, n: int, generator: torch.Generator | None = None):
    """Official-style sampling: n stratified samples across the box. -> t, delta_t (R, n)."""
    tn, tf, ok = ray_box(o, d, lo, hi)
    tf = torch.where(ok, tf, tn)
    return stratified(tn, tf, n, generator)


def shell_samples(o, d, t_hit, hit, lo, hi, cfg: SamplerConfig, radius_mm: float,
                  generator: torch.Generator | None = None):
    """Shell sampler (see module doc). -> t (R, S), delta_t (R, S), S = n_shell + n_front.

    o, d (R, 3) model mm; t_hit (R,) depth of the CAD hit (ignored where ~hit);
    hit (R,) bool; lo/hi (3,) the enlarged box; ``radius_mm`` converts ``shell_eps``.
    """
    tn, tf, ok = ray_box(o, d, lo, hi)
    tf = torch.where(ok, tf, tn)
    # eps is a distance in field units: along the ray, t scales with 1 / |d|
    eps_t = cfg.shell_eps * radius_mm / d.norm(dim=-1)
    a = torch.maximum(t_hit - eps_t, tn)
    b = t_hit + eps_t
    S = cfg.n_shell + cfg.n_front
    t_miss, w_miss = stratified(tn, tf, S, generator)
    t_sh, w_sh = stratified(a, b, cfg.n_shell, generator)
    if cfg.n_front > 0:
        t_fr, w_fr = stratified(tn, torch.maximum(a, tn), cfg.n_front, generator)
        t_sh, w_sh = torch.cat([t_fr, t_sh], 1), torch.cat([w_fr, w_sh], 1)
    h = hit[:, None]
    return torch.where(h, t_sh, t_miss), torch.where(h, w_sh, w_miss)
