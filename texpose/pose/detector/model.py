"""CenterNet (Zhou et al. 2019, "Objects as Points") on the ImageNet-pretrained EfficientNet-Lite0.

Image (B, 3, H, W) in [0, 1] -> at stride 4 (h = H / 4, w = W / 4):
- ``heat`` (B, C, h, w) logits of each object's amodal box centre (a Gaussian peak per instance),
- ``size`` (B, 2, h, w) box width and height in output cells,
- ``offset`` (B, 2, h, w) the centre's sub-cell position.
Neck: a top-down pyramid (1 x 1 laterals of the stride-4/8/16 features, upsample, add, 3 x 3 conv),
then one shared 3 x 3 trunk and a 1 x 1 output per map.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..backbones import EfficientNetLite, conv_bn_relu, load_lite0_imagenet
from .config import DetectConfig, DetectorModelConfig

HEAT_PRIOR = 0.01  # initial centre probability (focal-loss init: the empty maps start near their loss minimum)


def _out(cin: int, cout: int, bias: float = 0.0) -> nn.Conv2d:
    c = nn.Conv2d(cin, cout, 1)
    nn.init.constant_(c.bias, bias)
    return c


class CenterNet(nn.Module):
    def __init__(self, cfg: DetectorModelConfig, pretrained: bool = True):
        super().__init__()
        self.cfg = cfg
        enc = EfficientNetLite(last_block=10)  # stride 16, as the pose encoder
        self.encoder = load_lite0_imagenet(enc, cfg.backbone_weights) if pretrained and cfg.pretrained else enc
        c4, c8, c16 = self.encoder.channels[1:4]
        n = cfg.neck_width
        self.lat = nn.ModuleList([nn.Conv2d(c, n, 1) for c in (c4, c8, c16)])
        self.smooth = nn.ModuleList([conv_bn_relu(n, n) for _ in range(2)])
        # one 3 x 3 trunk shared by the three outputs (separate trunks cost 2 x 0.18 GFLOP per 320 x 240
        # image at stride 4, a third of the network, for no measured gain on CPU-sized budgets)
        self.trunk = nn.Sequential(nn.Conv2d(n, n, 3, 1, 1), nn.ReLU(inplace=True))
        self.heat = _out(n, cfg.num_classes, math.log(HEAT_PRIOR / (1 - HEAT_PRIOR)))
        self.size = _out(n, 2)
        self.offset = _out(n, 2)
        if cfg.channels_last:
            self.to(memory_format=torch.channels_last)

    def forward(self, img: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.cfg.channels_last:
            img = img.contiguous(memory_format=torch.channels_last)
        f2, f4, f8, f16 = self.encoder(img)
        p = self.lat[2](f16)
        for lat, smooth, f in ((self.lat[1], self.smooth[0], f8), (self.lat[0], self.smooth[1], f4)):
            p = smooth(lat(f) + F.interpolate(p, size=f.shape[-2:], mode="nearest"))
        p = self.trunk(p)
        return {"heat": self.heat(p), "size": self.size(p), "offset": self.offset(p)}


def draw_targets(boxes: np.ndarray, classes: np.ndarray, ignore: np.ndarray, num_classes: int, h: int, w: int,
                 stride: int) -> dict[str, np.ndarray]:
    """Training targets of one image from its amodal boxes (N, 4) [x, y, w, h] in input pixels,
    classes (N,) and ``ignore`` (N,) bool (barely visible: their region is neither positive nor
    negative) -> heat (C, h, w) in [0, 1] (1 at each centre cell), ignore (C, h, w) bool, and per
    positive: cell (M,) index into h*w, size (M, 2) and offset (M, 2) in cells.
    Gaussian widths follow the box (TTFNet: sigma = 0.54 x side / 6)."""
    heat = np.zeros((num_classes, h, w), np.float32)
    ign = np.zeros((num_classes, h, w), bool)
    idx, size, off = [], [], []
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for (x, y, bw, bh), c, skip in zip(boxes, classes, ignore):
        cx, cy, sw, sh = (x + bw / 2) / stride, (y + bh / 2) / stride, bw / stride, bh / stride
        ix, iy = int(cx), int(cy)
        if not (0 <= ix < w and 0 <= iy < h) or sw < 1 or sh < 1:
            continue  # centre outside the frame, or too small to see at this stride
        if skip:
            x0, y0 = max(int(x / stride), 0), max(int(y / stride), 0)
            ign[c, y0:int(math.ceil((y + bh) / stride)), x0:int(math.ceil((x + bw) / stride))] = True
            continue
        sx, sy = max(0.54 * sw / 6, 0.5), max(0.54 * sh / 6, 0.5)
        g = np.exp(-((xx - ix) ** 2 / (2 * sx ** 2) + (yy - iy) ** 2 / (2 * sy ** 2)))
        heat[c] = np.maximum(heat[c], g)
        heat[c, iy, ix] = 1.0
        idx.append(iy * w + ix)
        size.append((sw, sh))
        off.append((cx - ix, cy - iy))
    ign &= heat < 1  # a centre is always a positive
    return {"heat": heat, "ignore": ign, "cell": np.asarray(idx, np.int64),
            "size": np.asarray(size, np.float32).reshape(-1, 2), "offset": np.asarray(off, np.float32).reshape(-1, 2)}


def detector_losses(out: dict[str, torch.Tensor], t: dict[str, torch.Tensor], w_size: float, w_offset: float) \
        -> dict[str, torch.Tensor]:
    """CenterNet: penalty-reduced focal loss on the heat maps (alpha 2, beta 4, per positive), L1 on the
    size and offset at the positive cells. ``t``: heat (B, C, h, w), ignore (B, C, h, w) bool, cell (M,)
    index into B*h*w, size (M, 2), offset (M, 2) (:func:`draw_targets` of each image, collated)."""
    logit = out["heat"].float()
    gt = t["heat"]
    pos = gt >= 1.0
    neg = ~pos & ~t["ignore"]
    logp, log1mp = F.logsigmoid(logit), F.logsigmoid(-logit)
    p = logit.sigmoid()
    n_pos = pos.sum().clamp_min(1)
    focal = -((1 - p) ** 2 * logp)[pos].sum() - ((1 - gt) ** 4 * p ** 2 * log1mp)[neg].sum()
    loss_heat = focal / n_pos
    cell = t["cell"]
    size = out["size"].permute(0, 2, 3, 1).reshape(-1, 2)[cell]
    off = out["offset"].permute(0, 2, 3, 1).reshape(-1, 2)[cell]
    m = max(len(cell), 1)
    loss_size = (size - t["size"]).abs().sum() / m
    loss_off = (off - t["offset"]).abs().sum() / m
    total = loss_heat + w_size * loss_size + w_offset * loss_off
    return {"heat": loss_heat, "size": loss_size, "offset": loss_off, "total": total}


@torch.no_grad()
def decode(out: dict[str, torch.Tensor], cfg: DetectConfig, stride: int, scale_xy: tuple[float, float]) \
        -> list[list[tuple[int, list[float], float]]]:
    """Network output -> per image a list of (class index, [x, y, w, h] in image pixels, score):
    3 x 3 local maxima of each class's map above ``min_score``, then per class NMS at ``nms_iou``
    (OpenCV) and the ``top_k`` best. ``scale_xy``: image pixels per input pixel."""
    import cv2

    heat = out["heat"].float().sigmoid()
    peaks = heat == F.max_pool2d(heat, 3, 1, 1)
    B, C, h, w = heat.shape
    res = []
    for b in range(B):
        dets = []
        for c in range(C):
            ys, xs = torch.nonzero(peaks[b, c] & (heat[b, c] >= cfg.min_score), as_tuple=True)
            if len(ys) == 0:
                continue
            s = heat[b, c, ys, xs]
            order = torch.argsort(s, descending=True)[:100]
            ys, xs, s = ys[order], xs[order], s[order]
            off = out["offset"][b, :, ys, xs].float()
            # at least one input pixel: an untrained size head can say 0, and a box needs an area
            sz = out["size"][b, :, ys, xs].float().clamp_min(1.0 / stride)
            cx, cy = (xs + off[0]) * stride, (ys + off[1]) * stride
            bw, bh = sz[0] * stride, sz[1] * stride
            boxes = torch.stack([cx - bw / 2, cy - bh / 2, bw, bh], 1)
            boxes = boxes * torch.tensor([scale_xy[0], scale_xy[1]] * 2)
            keep = cv2.dnn.NMSBoxes(boxes.tolist(), s.tolist(), cfg.min_score, cfg.nms_iou, top_k=cfg.top_k)
            for k in np.asarray(keep, np.int64).reshape(-1)[:cfg.top_k]:
                dets.append((c, [round(float(v), 2) for v in boxes[k]], float(s[k])))
        res.append(dets)
    return res


__all__ = ["CenterNet", "draw_targets", "detector_losses", "decode"]
