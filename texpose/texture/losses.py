"""Losses of geometric pretraining (E_pre) and texture learning (E_rec, E_adv, E_reg).

Weights and forms follow the paper (TexPose, Chen et al., CVPR 2023) and its official code
(github.com/HanzhiC/TexPose):
E_pre = colour MSE inside the 3x3-eroded mask + 0.1 mask MSE + 0.1 (1 - min(d, d*) / max(d, d*));
E_rec = sum(M |I - C|^2 / beta^2) / sum(M) + mean(log beta) + 0.01 mean(sigma_t);
E_adv: surfel-conditioned patch GAN (RGB + NOCS + normal, 9 channels), non-saturating
BCE, R1 = 10 on real patches; E_reg: VGG feature MSE with synthetic padding
M_pad = M_syn (1 - M) plus lambda_fg = 5 times the foreground term.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.parametrizations import spectral_norm


def pretrain_loss(rgb, opacity, depth, rgb_gt, mask_gt, rgb_valid, depth_gt,
                  lambda_mask: float = 0.1, lambda_depth: float = 0.1,
                  front_weight: torch.Tensor | None = None, lambda_free: float = 0.0) -> dict[str, torch.Tensor]:
    """Per-ray tensors (R, 3) / (R,). rgb_valid: eroded mask (bool); mask_gt bool; depth mm.

    ``front_weight`` (R,): rendering weight the ray spends in front of the shell; with
    ``lambda_free`` > 0 it is pushed to 0 on rays that hit the CAD (free space in front of
    a known surface is known to be empty). Not in the paper: it makes the short CPU
    pretraining concentrate density at the surface, which the shell sampler relies on.
    """
    m = rgb_valid.float()
    l_rgb = (((rgb - rgb_gt) ** 2).sum(-1) * m).sum() / m.sum().clamp_min(1.0) / 3.0
    l_mask = ((opacity - mask_gt.float()) ** 2).mean()
    h = mask_gt
    if h.any():
        d, g = depth[h].clamp_min(1e-3), depth_gt[h]
        l_depth = (1.0 - torch.minimum(d, g) / torch.maximum(d, g)).mean()
    else:
        l_depth = rgb.new_zeros(())
    total = l_rgb + lambda_mask * l_mask + lambda_depth * l_depth
    l_free = rgb.new_zeros(())
    if front_weight is not None and lambda_free > 0 and h.any():
        l_free = front_weight[h].mean()
        total = total + lambda_free * l_free
    return {"total": total, "rgb": l_rgb.detach(), "mask": l_mask.detach(), "depth": l_depth.detach(),
            "free": l_free.detach()}


def rec_loss(rgb, beta, sigma_t, rgb_gt, mask, lambda_transient: float = 0.01) -> dict[str, torch.Tensor]:
    """Uncertainty-aware E_rec (NeRF-W). rgb (R, 3), beta (R,), sigma_t (R, S), mask (R,) bool."""
    m = mask.float()
    n = m.sum().clamp_min(1.0)
    l_col = ((((rgb - rgb_gt) ** 2).sum(-1) / beta ** 2) * m).sum() / n
    l_beta = (torch.log(beta) * m).sum() / n
    l_sig = sigma_t.mean()
    total = l_col + l_beta + lambda_transient * l_sig
    mse = ((((rgb - rgb_gt) ** 2).mean(-1)) * m).sum() / n
    return {"total": total, "rec": l_col.detach(), "logbeta": l_beta.detach(), "sigma_t": l_sig.detach(),
            "mse": mse.detach()}


class PatchDiscriminator(nn.Module):
    """Surfel-conditioned patch discriminator: (B, 9, P, P) [RGB, NOCS, normal] -> logits (B,).

    Spectral-normalised convs, instance norm, LeakyReLU(0.2).
    """

    def __init__(self, in_ch: int = 9, width: int = 64, patch: int = 16):
        super().__init__()
        layers: list[nn.Module] = []
        c, s = in_ch, patch
        w = width
        first = True
        while s > 2:
            layers.append(spectral_norm(nn.Conv2d(c, w, 4, 2, 1)))
            if not first:
                layers.append(nn.InstanceNorm2d(w, affine=True))
            layers.append(nn.LeakyReLU(0.2, inplace=True))
            c, s, first = w, s // 2, False
            w = min(w * 2, 256)
        self.body = nn.Sequential(*layers)
        self.head = spectral_norm(nn.Conv2d(c, 1, s, 1, 0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x)).flatten(1).mean(1)


def d_loss(D: PatchDiscriminator, real: torch.Tensor, fake: torch.Tensor, r1_gamma: float = 10.0):
    """Non-saturating BCE for D + R1 gradient penalty (gamma / 2 |grad D(real)|^2)."""
    real = real.detach().requires_grad_(r1_gamma > 0)
    lr_ = D(real)
    lf = D(fake.detach())
    loss = F.softplus(-lr_).mean() + F.softplus(lf).mean()
    r1 = real.new_zeros(())
    if r1_gamma > 0:
        g, = torch.autograd.grad(lr_.sum(), real, create_graph=True)
        r1 = g.pow(2).flatten(1).sum(1).mean()
        loss = loss + 0.5 * r1_gamma * r1
    return loss, r1.detach()


def g_adv_loss(D: PatchDiscriminator, fake: torch.Tensor) -> torch.Tensor:
    """Non-saturating generator loss softplus(-D(fake))."""
    return F.softplus(-D(fake)).mean()


def reg_loss(vgg: nn.Module, P: torch.Tensor, P_real: torch.Tensor, P_syn: torch.Tensor,
             M: torch.Tensor, M_syn: torch.Tensor, lambda_fg: float = 5.0) -> torch.Tensor:
    """E_reg of the paper (patches (B, 3, P, P), masks (B, 1, P, P) float):

    E_feat(P, M P_real + M_pad P_syn) + lambda_fg E_feat(M P + (1 - M) P_real, P_real),
    M_pad = M_syn (1 - M), E_feat = MSE of conv3_3 features.
    """
    M_pad = M_syn * (1.0 - M)
    target = M * P_real + M_pad * P_syn
    B = P.shape[0]
    f_pred = vgg(torch.cat([P, M * P + (1.0 - M) * P_real])).float()  # one batched pass each
    with torch.no_grad():
        f_tgt = vgg(torch.cat([target, P_real])).float()
    l1 = F.mse_loss(f_pred[:B], f_tgt[:B])
    l2 = F.mse_loss(f_pred[B:], f_tgt[B:])
    return l1 + lambda_fg * l2
