"""PoseNet: a GDR-Net-style encoder-decoder.

Crop (B, 3, S, S) -> per object: visible-mask logits (B, 1, S/2, S/2) and NOCS xyz
(B, 3, S/2, S/2) in [0, 1] (sigmoid). Encoder (:mod:`texpose.pose.backbones`, ``backbone``):
``resnet``, a half-width ResNet-18 layout trained from scratch (about 3.2 M parameters with
the decoder at width 32), or ``efficientnet-lite0``, ImageNet-pretrained EfficientNet-Lite0 up to
its stride-16 block (1.0 M parameters there). Decoder: bilinear upsampling with skip connections
from every level back to S/2. One output head per object, selected by ``obj_index``.

Optional Patch-PnP head (GDR-Net): from the (detached by default) maps and the
crop's pixel coordinates, regress an allocentric 6D rotation and the
scale-invariant translation SITE = ((o - c) / s, t_z s / (f D)) where o is the
projected object centre, c and s the crop's centre and side in image pixels, f the
focal length and D the model's NOCS box diagonal (computed from the crop intrinsics).
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry.rotations import rot6d_to_matrix
from .backbones import EfficientNetLite, ResNetEncoder, conv_bn_relu, load_lite0_imagenet
from .config import PoseModelConfig


def build_encoder(cfg: PoseModelConfig, pretrained: bool = True) -> nn.Module:
    """The encoder of ``cfg.backbone``; ``pretrained`` loads ImageNet weights where it has them
    (a model loaded from a checkpoint skips that: its weights come from the checkpoint)."""
    if cfg.backbone == "resnet":
        return ResNetEncoder(cfg.width, cfg.blocks)
    if cfg.backbone == "efficientnet-lite0":
        enc = EfficientNetLite(last_block=10)
        return load_lite0_imagenet(enc, cfg.backbone_weights) if pretrained and cfg.pretrained else enc
    raise ValueError(f"backbone {cfg.backbone!r}: not one of texpose.pose.config.BACKBONES")


class PatchPnPHead(nn.Module):
    """(B, 4 + 2, s, s) maps + coordinates -> (B, 6) allocentric rot6d and (B, 3) SITE."""

    def __init__(self, size: int, width: int = 64):
        super().__init__()
        self.convs = nn.Sequential(conv_bn_relu(6, width, 3, 2), conv_bn_relu(width, width, 3, 2),
                                   conv_bn_relu(width, width, 3, 2))
        n = width * (size // 8) ** 2
        self.fc = nn.Sequential(nn.Linear(n, 256), nn.ReLU(inplace=True), nn.Linear(256, 9))
        with torch.no_grad():  # start at identity rotation, centred object, typical depth ratio 1.5
            self.fc[-1].weight.mul_(0.01)
            self.fc[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0, 0, 0, 1.5]))

    def forward(self, x):
        y = self.fc(self.convs(x).flatten(1))
        return y[:, :6], y[:, 6:]


class PoseNet(nn.Module):
    """Built from a PoseModelConfig. forward(img (B,3,S,S), obj_index (B,) or None) -> dict with
    mask_logits (B, 1, s, s), xyz (B, 3, s, s), with amodal_mask amodal_logits (B, 1, s, s) and, with the
    head, rot6d_allo (B, 6), site (B, 3)."""

    def __init__(self, cfg: PoseModelConfig, pretrained: bool = True):
        super().__init__()
        self.cfg = cfg
        self.encoder = build_encoder(cfg, pretrained)
        chans = self.encoder.channels  # finest (S/2) first
        d, f = cfg.decoder_width, cfg.decoder_fine_width or cfg.decoder_width
        width = [f] + [d] * (len(chans) - 1)  # per level, finest first
        # skip connections from every level; the coarsest one starts the decoder
        self.lateral = nn.ModuleList([nn.Conv2d(c, w, 1) for c, w in zip(chans, width)])
        self.refine = nn.ModuleList([conv_bn_relu(w, w) for w in width[:-1]])
        # a narrower finest level: d -> f channels before upsampling to it (absent when f == d)
        self.narrow = nn.Conv2d(d, f, 1) if f != d else None
        self.out_conv = conv_bn_relu(f, f)
        self.head = nn.Conv2d(f, cfg.channels_per_object * cfg.num_objects, 1)
        self.patch_pnp = PatchPnPHead(cfg.output_size) if cfg.patch_pnp else None
        s = cfg.output_size
        g = (torch.arange(s, dtype=torch.float32) + 0.5) / s - 0.5
        yy, xx = torch.meshgrid(g, g, indexing="ij")
        self.register_buffer("coords", torch.stack([xx, yy])[None], persistent=False)
        # NHWC: oneDNN's convolutions run faster on a CPU (benchmarks/pose_throughput.py);
        # .to(device) and load_state_dict keep the layout
        self._fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format
        self.to(memory_format=self._fmt)

    def forward(self, img: torch.Tensor, obj_index: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        B, C, H, W = img.shape
        S = self.cfg.input_size
        if C != 3 or H != S or W != S:
            raise ValueError(f"PoseNet expects (B, 3, {S}, {S}) crops, got {tuple(img.shape)}")
        feats = self.encoder(img.contiguous(memory_format=self._fmt))
        y = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            if i == 0 and self.narrow is not None:
                y = self.narrow(y)
            y = F.interpolate(y, size=feats[i].shape[-2:], mode="bilinear", align_corners=False)
            y = self.refine[i](y + self.lateral[i](feats[i]))
        out = self.head(self.out_conv(y)).reshape(B, self.cfg.num_objects, self.cfg.channels_per_object,
                                                  *y.shape[-2:])
        if obj_index is None:
            if self.cfg.num_objects != 1:
                raise ValueError("a multi-object PoseNet needs obj_index (B,)")
            obj_index = torch.zeros(B, dtype=torch.long, device=img.device)
        out = out[torch.arange(B, device=img.device), obj_index.long()]
        res = {"mask_logits": out[:, :1], "xyz": torch.sigmoid(out[:, 1:4])}
        if self.cfg.amodal_mask:
            res["amodal_logits"] = out[:, 4:5]
        if self.patch_pnp is not None:
            maps = torch.cat([res["xyz"], torch.sigmoid(res["mask_logits"])], 1)
            if self.cfg.patch_pnp_detach:
                maps = maps.detach()
            rot6d, site = self.patch_pnp(torch.cat([maps, self.coords.expand(B, -1, -1, -1)], 1))
            res["rot6d_allo"], res["site"] = rot6d, site
        return res

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # checkpoints from before the encoder was its own module name its parts stem.*, stages.*
        sd = {("encoder." + k if k.startswith(("stem.", "stages.")) else k): v for k, v in state_dict.items()}
        return super().load_state_dict(sd, strict=strict, assign=assign)


def site_targets(T_m2c: torch.Tensor, K_crop: torch.Tensor, size: int, diag: torch.Tensor) -> torch.Tensor:
    """SITE (B, 3) of poses T_m2c (B, 4, 4) mm seen by crop intrinsics K_crop (B, 3, 3) of a
    size x size crop; diag (B,) the model's NOCS box diagonal, mm.

    ((o - c) / s, t_z s / (f D)) in image terms equals ((o' + 0.5) / S - 0.5, t_z S / (f' D))
    in crop terms (o', f' of the crop camera), so the crop intrinsics suffice."""
    t = T_m2c[:, :3, 3]
    p = torch.einsum("bij,bj->bi", K_crop, t)
    o = p[:, :2] / p[:, 2:3]
    return torch.cat([(o + 0.5) / size - 0.5, (t[:, 2] * size / (K_crop[:, 0, 0] * diag))[:, None]], 1)


def decode_site(rot6d_allo: torch.Tensor, site: torch.Tensor, K_crop: torch.Tensor, size: int,
                diag: torch.Tensor) -> torch.Tensor:
    """Head outputs -> egocentric T_m2c (B, 4, 4) mm (inverse of :func:`site_targets`)."""
    from ..geometry.rotations import allocentric_to_egocentric_torch

    tz = site[:, 2] * K_crop[:, 0, 0] * diag / size
    o = (site[:, :2] + 0.5) * size - 0.5
    ray = torch.linalg.solve(K_crop, torch.cat([o, torch.ones_like(o[:, :1])], 1).unsqueeze(-1)).squeeze(-1)
    t = ray * tz[:, None]
    R = allocentric_to_egocentric_torch(rot6d_to_matrix(rot6d_allo), t)
    T = torch.eye(4, dtype=R.dtype, device=R.device).repeat(len(R), 1, 1)
    T[:, :3, :3], T[:, :3, 3] = R, t
    return T


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
