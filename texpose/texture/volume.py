"""Volume rendering (NeRF quadrature) with optional NeRF-W transient component.

For samples k along a ray with step delta_k: alpha_k = 1 - exp(-(sigma_s + sigma_t) delta_k),
transmittance T_k = prod_{j<k} (1 - alpha_j); static weight T_k (1 - exp(-sigma_s delta_k)),
transient weight T_k (1 - exp(-sigma_t delta_k)); colour = sum of both weighted colours;
beta = sum_k w_t,k beta_k + beta_min (NeRF-W). Background is black (opacity < 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Composite:
    """Per-ray results: rgb (R, 3), opacity (R,), depth (R,) (expected t / opacity),
    beta (R,) or None, weights (R, S)."""

    rgb: torch.Tensor
    opacity: torch.Tensor
    depth: torch.Tensor
    beta: torch.Tensor | None
    weights: torch.Tensor


def _transmittance(tau: torch.Tensor) -> torch.Tensor:
    """tau (R, S) optical thickness per sample -> T_k = exp(-sum_{j<k} tau_j)."""
    cum = torch.cumsum(tau, dim=-1)
    return torch.exp(-torch.cat([torch.zeros_like(cum[:, :1]), cum[:, :-1]], -1))


def composite(sigma: torch.Tensor, rgb: torch.Tensor, delta: torch.Tensor, t: torch.Tensor,
              sigma_t: torch.Tensor | None = None, rgb_t: torch.Tensor | None = None,
              beta_t: torch.Tensor | None = None, beta_min: float = 0.05) -> Composite:
    """sigma (R, S), rgb (R, S, 3), delta (R, S) field units, t (R, S) mm [+ transient]."""
    tau_s = sigma * delta
    if sigma_t is None:
        T = _transmittance(tau_s)
        w = T * (1.0 - torch.exp(-tau_s))
        col = (w[..., None] * rgb).sum(1)
        beta = None
        w_all = w
    else:
        tau_t = sigma_t * delta
        T = _transmittance(tau_s + tau_t)
        w = T * (1.0 - torch.exp(-tau_s))
        wt = T * (1.0 - torch.exp(-tau_t))
        col = (w[..., None] * rgb).sum(1) + (wt[..., None] * rgb_t).sum(1)
        beta = (wt * beta_t).sum(1) + beta_min
        w_all = w + wt
    op = w_all.sum(1)
    depth = (w_all * t).sum(1) / op.clamp_min(1e-6)
    return Composite(col, op, depth, beta, w_all)
