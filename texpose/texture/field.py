"""The object-centric neural field of TexPose (paper sec. 3.2, NeRF-W style heads).

- :class:`PositionalEncoding`: ``[x, sin(2^k x), cos(2^k x)]``, k < n_freqs (NeRF).
- :class:`GeometryMLP` h_sigma: PE(x) -> depth x width ReLU MLP with a skip
  (input concatenated again before layer ``skip``) -> softplus density + feature.
  Pretrained on CAD renders, then frozen.
- ``pre_head``: throw-away radiance for pretraining (feature + PE(d) -> RGB).
- :class:`StaticHead` h_c^s: feature + PE(d) + [PE(x) and/or a hash grid of x] +
  lighting code tau^a -> RGB. The paper feeds PE(x); on CPU the texture learner adds a
  multi-resolution hash grid (:mod:`texpose.texture.encoding`, finest cell = one
  training-pixel footprint) that learns surface detail in hundreds instead of tens of
  thousands of steps (LM-O duck: see benchmarks/texture.py and the README).
- :class:`TransientHead` h_c^t: feature + transient code tau^t -> RGB, density, beta.

The paper/official sizes are geometry 8 x 256 (skip at 4), heads 3 x 256, codes
48-d / 16-d, PE 10 / 4 frequencies. :class:`FieldConfig` keeps the structure and
exposes width/depth; the CPU defaults here are narrower (128) for speed.

Stable query API for baking::

    field = load_texture_field("out/texture.pt", device="cpu")
    rgb = field.query_static(points_m, view_dirs_m, lighting=None)  # (N, 3) in [0, 1]
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import FieldConfig
from .encoding import HashGrid, c2f_weights
from .frame import FieldFrame


class PositionalEncoding(nn.Module):
    """(..., D) -> (..., D * (1 + 2 n_freqs)): identity, then sin/cos at 2^k (NeRF)."""

    def __init__(self, n_freqs: int, include_input: bool = True):
        super().__init__()
        self.n_freqs = n_freqs
        self.include_input = include_input
        self.register_buffer("freqs", 2.0 ** torch.arange(n_freqs, dtype=torch.float32), persistent=False)

    def out_dim(self, in_dim: int) -> int:
        return in_dim * (int(self.include_input) + 2 * self.n_freqs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = (x[..., None, :] * self.freqs[:, None]).flatten(-2)  # (..., n_freqs * D)
        parts = [x] if self.include_input else []
        return torch.cat(parts + [torch.sin(xf), torch.cos(xf)], dim=-1)


def _mlp(in_dim: int, width: int, depth: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, width), nn.ReLU(inplace=True)]
        d = width
    return nn.Sequential(*layers)


class GeometryMLP(nn.Module):
    """h_sigma: PE(x) (N, Dx) -> density (N,) >= 0 and feature (N, width)."""

    def __init__(self, in_dim: int, width: int = 256, depth: int = 8, skip: int = 4,
                 density_scale: float = 1.0):
        super().__init__()
        self.density_scale = density_scale
        self.skip = skip if 0 < skip < depth else -1
        self.layers = nn.ModuleList()
        d = in_dim
        for i in range(depth):
            if i == self.skip:
                d += in_dim
            self.layers.append(nn.Linear(d, width))
            d = width
        self.sigma = nn.Linear(width, 1)
        nn.init.constant_(self.sigma.bias, -6.0)  # start (almost) empty
        self.feature = nn.Linear(width, width)

    def forward(self, x_enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = x_enc
        for i, layer in enumerate(self.layers):
            if i == self.skip:
                h = torch.cat([h, x_enc], -1)
            h = F.relu(layer(h))
        return F.softplus(self.sigma(h)[..., 0]) * self.density_scale, self.feature(h)


class StaticHead(nn.Module):
    """h_c^s: [feature, PE(d), PE(x), tau^a] -> RGB in [0, 1]."""

    def __init__(self, in_dim: int, width: int, depth: int):
        super().__init__()
        self.mlp = _mlp(in_dim, width, depth)
        self.rgb = nn.Linear(width, 3)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.rgb(self.mlp(h)))


class TransientHead(nn.Module):
    """h_c^t: [feature, tau^t] -> RGB (sigmoid), density (softplus), beta (softplus)."""

    def __init__(self, in_dim: int, width: int, depth: int, density_scale: float = 1.0):
        super().__init__()
        self.density_scale = density_scale
        self.mlp = _mlp(in_dim, width, depth)
        self.out = nn.Linear(width, 5)
        with torch.no_grad():  # start with (almost) no transient matter
            self.out.bias[3] = -4.0

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        o = self.out(self.mlp(h))
        return (torch.sigmoid(o[..., :3]), F.softplus(o[..., 3]) * self.density_scale,
                F.softplus(o[..., 4]))


class TextureField(nn.Module):
    """Geometry branch + pretraining head + static/transient texture heads.

    All network inputs are in field units (see :mod:`texpose.texture.frame`);
    :meth:`query_static` takes model-frame millimetres.
    """

    def __init__(self, cfg: FieldConfig, frame: FieldFrame):
        super().__init__()
        self.cfg = cfg
        self.frame = frame
        self.pe_x = PositionalEncoding(cfg.xyz_freqs)
        self.pe_d = PositionalEncoding(cfg.dir_freqs)
        dx, dd = self.pe_x.out_dim(3), self.pe_d.out_dim(3)
        W = cfg.geo_width
        self.geometry = GeometryMLP(dx, W, cfg.geo_depth, cfg.geo_skip, cfg.density_scale)
        self.pre_head = nn.Sequential(nn.Linear(W + dd, W // 2), nn.ReLU(inplace=True), nn.Linear(W // 2, 3))
        if cfg.texture_encoding not in ("pe", "hashgrid", "pe+hashgrid"):
            raise ValueError(f"texture_encoding must be 'pe', 'hashgrid' or 'pe+hashgrid', "
                             f"got {cfg.texture_encoding!r}")
        if cfg.static_colour not in ("volume", "surface"):
            raise ValueError(f"static_colour must be 'volume' or 'surface', got {cfg.static_colour!r}")
        self.use_pe_x = cfg.texture_encoding != "hashgrid"
        k = cfg.xyz_freqs if cfg.static_pe_freqs is None else min(int(cfg.static_pe_freqs), cfg.xyz_freqs)
        # PE layout: [x (3), sin (n_freqs * 3), cos (n_freqs * 3)], lowest frequencies first
        n = cfg.xyz_freqs * 3
        self.register_buffer("pe_keep", torch.cat([torch.arange(3 + 3 * k), 3 + n + torch.arange(3 * k)]),
                             persistent=False)
        self.grid = None
        self.pe_weights: torch.Tensor | None = None  # (len(pe_keep),) coarse-to-fine; None: all 1
        dt = len(self.pe_keep) if self.use_pe_x else 0
        if "hashgrid" in cfg.texture_encoding:
            self.grid = HashGrid(cfg.grid_levels, cfg.grid_features, cfg.grid_log2_table, cfg.grid_base_res,
                                 cfg.grid_max_res)
            dt += self.grid.out_dim
        self.static = StaticHead(W + (dd if cfg.static_view_dirs else 0) + dt + cfg.lighting_dim, cfg.head_width,
                                 cfg.head_depth)
        self.transient = TransientHead(W + cfg.transient_dim, cfg.head_width, cfg.head_depth,
                                       cfg.density_scale)
        n = max(int(cfg.n_images), 1)
        self.lighting = nn.Embedding(n, cfg.lighting_dim)
        self.transient_codes = nn.Embedding(n, cfg.transient_dim)
        nn.init.normal_(self.lighting.weight, std=0.01)
        nn.init.normal_(self.transient_codes.weight, std=0.01)

    # ---------------------------------------------------------------- branches
    def geometry_at(self, x_f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x_f (N, 3) -> density (N,), feature (N, W), PE(x) (N, Dx)."""
        enc = self.pe_x(x_f)
        sigma, feat = self.geometry(enc)
        return sigma, feat, enc

    def pretrain_rgb(self, feat: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.pre_head(torch.cat([feat, self.pe_d(d)], -1)))

    def static_rgb(self, feat: torch.Tensor, x_f: torch.Tensor, x_enc: torch.Tensor, d: torch.Tensor,
                   light: torch.Tensor) -> torch.Tensor:
        """feat (N, W), x_f (N, 3) field units, x_enc = PE(x_f), d (N, 3), light (N, Dl) or (Dl,)
        -> RGB (N, 3)."""
        light = light.expand(feat.shape[0], -1) if light.dim() == 1 else light
        if self.use_pe_x and len(self.pe_keep) < x_enc.shape[-1]:
            x_enc = x_enc[..., self.pe_keep]
        if self.use_pe_x and self.pe_weights is not None:
            x_enc = x_enc * self.pe_weights.to(x_enc.dtype)
        parts = [feat] + ([self.pe_d(d)] if self.cfg.static_view_dirs else []) + ([x_enc] if self.use_pe_x else [])
        if self.grid is not None:
            parts.append(self.grid(x_f).to(feat.dtype))
        return self.static(torch.cat(parts + [light.to(feat.dtype)], -1))

    def transient_out(self, feat: torch.Tensor, code: torch.Tensor):
        code = code.expand(feat.shape[0], -1) if code.dim() == 1 else code
        return self.transient(torch.cat([feat, code.to(feat.dtype)], -1))

    def lighting_code(self, lighting: str | int | None = None) -> torch.Tensor:
        """Code (lighting_dim,): None/'mean' = mean over training images, 'zero', or an index."""
        w = self.lighting.weight
        if lighting is None or lighting == "mean":
            return w.mean(0)
        if lighting == "zero":
            return torch.zeros_like(w[0])
        if isinstance(lighting, (int, np.integer)):
            if not 0 <= int(lighting) < w.shape[0]:
                raise ValueError(f"lighting index {lighting} out of range 0..{w.shape[0] - 1}")
            return w[int(lighting)]
        raise ValueError(f"lighting must be None, 'mean', 'zero' or an image index, got {lighting!r}")

    def set_coarse_to_fine(self, progress: float | None, start_levels: float = 2.0, start_freqs: float = 3.0) -> None:
        """BARF's coarse-to-fine window on what the static head sees of x: at ``progress`` 0 only
        ``start_levels`` hash-grid levels and ``start_freqs`` PE frequencies, all at 1; None: off."""
        if progress is None:
            self.pe_weights = None
            if self.grid is not None:
                self.grid.level_weights = None
            return
        p = min(max(float(progress), 0.0), 1.0)
        dev = self.lighting.weight.device
        if self.grid is not None:
            L = self.grid.levels
            self.grid.level_weights = c2f_weights(start_levels + p * (L - start_levels), L).to(dev)
        if self.use_pe_x:
            k = (len(self.pe_keep) - 3) // 6  # kept frequencies: [x, sin (3k), cos (3k)]
            w = c2f_weights(start_freqs + p * (k - start_freqs), k).repeat_interleave(3)
            self.pe_weights = torch.cat([torch.ones(3), w, w]).to(dev)

    def texture_params(self) -> list[nn.Parameter]:
        """Head weights (the hash table is separate: :meth:`grid_params`)."""
        return list(self.static.parameters()) + list(self.transient.parameters())

    def grid_params(self) -> list[nn.Parameter]:
        return [self.grid.table] if self.grid is not None else []

    def embedding_params(self) -> list[nn.Parameter]:
        return [self.lighting.weight, self.transient_codes.weight]

    def freeze_geometry(self) -> None:
        for p in list(self.geometry.parameters()) + list(self.pre_head.parameters()):
            p.requires_grad_(False)

    # ---------------------------------------------------------------- baking API
    @torch.no_grad()
    def query_static(self, points_m, view_dirs_m, lighting: str | int | None = None,
                     chunk: int = 65536):
        """Static colour at model-frame points.

        points_m (N, 3) mm in the CAD model frame; view_dirs_m (N, 3) unit directions
        *from the camera towards the point*, in the model frame; lighting: None or
        'mean' (mean training code, default), 'zero', or a training-image index.
        Returns (N, 3) float RGB in [0, 1]: numpy float32 for numpy input, else a tensor.
        """
        as_numpy = not isinstance(points_m, torch.Tensor)
        dev = next(self.parameters()).device
        p = torch.as_tensor(np.asarray(points_m) if as_numpy else points_m, dtype=torch.float32, device=dev)
        d = torch.as_tensor(np.asarray(view_dirs_m) if as_numpy else view_dirs_m, dtype=torch.float32,
                            device=dev)
        if p.shape != d.shape or p.dim() != 2 or p.shape[1] != 3:
            raise ValueError(f"points_m and view_dirs_m must both be (N, 3), got {tuple(p.shape)} "
                             f"and {tuple(d.shape)}")
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        light = self.lighting_code(lighting)
        out = []
        was_training = self.training
        self.eval()
        for i in range(0, p.shape[0], chunk):
            x_f = self.frame.to_field(p[i:i + chunk])
            _, feat, enc = self.geometry_at(x_f)
            out.append(self.static_rgb(feat, x_f, enc, d[i:i + chunk], light))
        self.train(was_training)
        rgb = torch.cat(out) if out else torch.zeros((0, 3), device=dev)
        return rgb.cpu().numpy().astype(np.float32) if as_numpy else rgb

    # ---------------------------------------------------------------- persistence
    def state(self) -> dict:
        """Everything needed to rebuild the field (goes into checkpoints)."""
        return {"field_config": asdict(self.cfg),
                # Python floats (a frame rebuilt from an old checkpoint may hold numpy ones): plain data
                "frame": {"center_mm": [float(x) for x in self.frame.center_mm],
                          "radius_mm": float(self.frame.radius_mm),
                          "half_extent_mm": [float(x) for x in self.frame.half_extent_mm
                                             or [self.frame.radius_mm] * 3]},
                "field": self.state_dict()}


def build_field(state: dict, device: str | torch.device = "cpu") -> TextureField:
    """Rebuild a field from :meth:`TextureField.state` (or a checkpoint holding one)."""
    try:
        # what checkpoints written before these options existed used
        old = {"texture_encoding": "pe", "static_view_dirs": True, "static_colour": "volume"}
        cfg = FieldConfig(**{**old, **state["field_config"]})
        fr = state["frame"]
        frame = FieldFrame(tuple(fr["center_mm"]), float(fr["radius_mm"]), tuple(fr["half_extent_mm"]))
        field = TextureField(cfg, frame)
        field.load_state_dict(state["field"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ValueError(f"not a texpose texture-field state ({type(e).__name__}: {e})") from e
    return field.to(device)


def load_texture_field(path: str | Path, device: str | torch.device = "cpu") -> TextureField:
    """Load a trained field (a pretraining or texture checkpoint) in eval mode; a missing, damaged or
    foreign file raises :class:`DataError` naming it (as data only: a file that would run code when
    unpickled is refused, see :mod:`texpose.checkpoint`)."""
    from ..checkpoint import load_torch_file
    from ..data.io import DataError

    path = Path(path)
    state = load_torch_file(path, "texture checkpoint", device)
    if not isinstance(state, dict):
        raise DataError(f"{path}: not a texpose texture checkpoint (no texture-field state in it)")
    try:
        field = build_field(state, device)
    except ValueError as e:
        raise DataError(f"{path}: {e}") from None
    return field.eval()
