"""Multi-resolution hash-grid encoding (Instant-NGP, Mueller et al. 2022) in plain torch.

Why here: the texture heads must learn a high-frequency surface texture in a few
hundred CPU iterations. With a NeRF positional encoding the static head needs tens of
thousands of steps to get sharp; a trainable grid stores the texture locally, so each
step only moves the few table entries around the sampled surface points. The
geometry branch keeps the paper's positional encoding (it is pretrained, then frozen).

``HashGrid(x)``: x (N, 3) in field units [-1, 1]^3 -> (N, levels * features). Level l
has resolution ``base_res * growth^l``; levels with at most ``table_size`` vertices
index a dense grid, finer ones hash the integer vertex (the NGP primes). Trilinear
interpolation of the 8 corners; gradients flow to the table entries only.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

_PRIMES = (1, 2654435761, 805459861)


class HashGrid(nn.Module):
    """(N, 3) field units -> (N, levels * features) trilinear multi-resolution features."""

    def __init__(self, levels: int = 12, features: int = 2, log2_table: int = 17, base_res: int = 16,
                 max_res: int = 1024, init_std: float = 1e-4):
        super().__init__()
        self.levels, self.features = levels, features
        T = 2 ** log2_table
        growth = math.exp((math.log(max_res) - math.log(base_res)) / max(levels - 1, 1))
        res = [int(math.floor(base_res * growth ** i)) for i in range(levels)]
        sizes = [min((r + 1) ** 3, T) for r in res]
        self.res = res
        self.dense = [(r + 1) ** 3 <= T for r in res]
        offsets = [0]
        for s in sizes:
            offsets.append(offsets[-1] + s)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.long), persistent=False)
        self.table = nn.Parameter(torch.empty(offsets[-1], features).uniform_(-init_std, init_std))
        corners = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=torch.long)
        self.register_buffer("corners", corners, persistent=False)
        # (levels,) weights of the levels' features (coarse-to-fine pose refinement); None: all 1
        self.level_weights: torch.Tensor | None = None

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = ((x.float() + 1.0) * 0.5).clamp(0.0, 1.0)  # (N, 3) in the unit cube
        outs = []
        for lvl, r in enumerate(self.res):
            p = u * r
            p0 = p.floor().long().clamp_max(r - 1)
            w = p - p0  # (N, 3) trilinear fractions
            v = p0[:, None, :] + self.corners[None]  # (N, 8, 3) integer vertices
            size = int(self.offsets[lvl + 1] - self.offsets[lvl])
            if self.dense[lvl]:
                idx = (v[..., 0] * (r + 1) + v[..., 1]) * (r + 1) + v[..., 2]
            else:
                idx = (v[..., 0] * _PRIMES[0]) ^ (v[..., 1] * _PRIMES[1]) ^ (v[..., 2] * _PRIMES[2])
                idx = idx % size
            # index_select, not table[idx]: its backward (index_add_) is deterministic on CPU threads and 3x
            # faster; advanced indexing accumulates its gradient in thread order (run-to-run 1e-6 differences)
            f = self.table.index_select(0, (idx + self.offsets[lvl]).reshape(-1)).view(*idx.shape, -1)  # (N, 8, F)
            c = self.corners[None].to(w.dtype)
            cw = (c * w[:, None, :] + (1 - c) * (1 - w[:, None, :])).prod(-1)  # (N, 8)
            out = (f * cw[..., None]).sum(1)
            if self.level_weights is not None:
                out = out * self.level_weights[lvl]
            outs.append(out)
        return torch.cat(outs, -1)


def c2f_weights(alpha: float, n: int) -> torch.Tensor:
    """BARF's coarse-to-fine window (n,) over encoding bands: band k gets
    (1 - cos(pi * clamp(alpha - k, 0, 1))) / 2 (Lin et al. 2021)."""
    k = torch.arange(n, dtype=torch.float32)
    return (1.0 - torch.cos(math.pi * (alpha - k).clamp(0.0, 1.0))) / 2.0
