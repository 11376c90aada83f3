"""Labels of a rendered frame, from the exact passes of the same render.

The Blender adapter renders with pixel-centre samples (filter width ~0), so the
Object Index and Z passes are point samples at OpenCV pixel centres. From them:
visible masks (index), depth (Z is planar depth along the camera axis), model
coordinates by back-projecting Z at pixel centres through the saved cam_K and
pose (exact by construction: they reproject onto their pixels), NOCS, and
normals (the Normal pass, world -> camera). The amodal masks ``mask/`` (whole
silhouettes behind occluders, which no pass of the render can see) and the
amodal ``bbox_obj`` come from ray casting the same meshes, as bop_toolkit does.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..data.bop import GTInfo
from ..data.gt_masks import amodal_bbox, bbox_from_mask
from ..geometry.camera import backproject
from ..geometry.mesh import Mesh, nocs_from_points
from ..geometry.raycast import MeshRaycaster
from .plan import FramePlan

BACKGROUND_DEPTH = 1e8  # Blender writes 1e10 m where a ray hits nothing


@dataclass
class RenderPasses:
    """Raw passes at the rendered (possibly supersampled) resolution.

    rgba (Hs, Ws, 4) linear, premultiplied alpha; index (Hs, Ws) int (object
    pass index, 0 = none); depth_mm (Hs, Ws) planar depth (inf = nothing hit);
    normal_w (Hs, Ws, 3) world-frame normals.
    """

    rgba: np.ndarray
    index: np.ndarray
    depth_mm: np.ndarray
    normal_w: np.ndarray


@dataclass
class FrameLabels:
    """Everything written for one frame (H, W at output resolution).

    rgb (H, W, 3) uint8 sRGB; depth_mm (H, W) (0 = no surface); inst (H, W) int
    (target instance index, -1 elsewhere); masks / masks_visib (N, H, W) bool;
    xyz_m (H, W, 3) model mm of the visible target (0 elsewhere); nocs (H, W, 3);
    normal_c (H, W, 3) camera-frame unit normals (0 where no surface); infos.
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    inst: np.ndarray
    masks: np.ndarray
    masks_visib: np.ndarray
    xyz_m: np.ndarray
    nocs: np.ndarray
    normal_c: np.ndarray
    infos: list[GTInfo]


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def to_uint8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def background_image(path: str, height: int, width: int, flip: bool, offset) -> np.ndarray:
    """A photo resized to cover (H, W), cropped at a random ``offset`` in [0, 1]^2,
    optionally mirrored: (H, W, 3) float sRGB in [0, 1]."""
    from ..data.io import read_rgb

    img = read_rgb(path)
    h, w = img.shape[:2]
    s = max(height / h, width / w)
    nh, nw = max(height, int(np.ceil(h * s))), max(width, int(np.ceil(w * s)))
    img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    y0 = int(round(offset[1] * (nh - height)))
    x0 = int(round(offset[0] * (nw - width)))
    img = img[y0:y0 + height, x0:x0 + width]
    if flip:
        img = img[:, ::-1]
    return img.astype(np.float32) / 255.0


def downsample(x: np.ndarray, s: int) -> np.ndarray:
    """Box filter by an integer factor s: (s H, s W, ...) -> (H, W, ...)."""
    if s == 1:
        return x
    H, W = x.shape[0] // s, x.shape[1] // s
    return x.reshape(H, s, W, s, *x.shape[2:]).mean(axis=(1, 3))


def compute_labels(passes: RenderPasses, plan: FramePlan, meshes: dict[int, Mesh],
                   casters: dict[int, MeshRaycaster], supersample: int = 1,
                   amodal: bool = True) -> FrameLabels:
    """Turn a render's passes into BOP labels (see the module docstring)."""
    s = supersample
    H, W, K = plan.height, plan.width, plan.cam_K
    c = s // 2  # the sub-pixel whose centre is the output pixel centre
    index = passes.index[c::s, c::s]
    depth = passes.depth_mm[c::s, c::s].astype(np.float64)
    normal_w = passes.normal_w[c::s, c::s]
    if index.shape != (H, W):
        raise ValueError(f"passes of shape {passes.index.shape} do not match {H}x{W} x{s}")
    n = len(plan.instances)
    hit = np.isfinite(depth) & (depth < BACKGROUND_DEPTH)
    depth = np.where(hit, depth, 0.0)
    inst = np.where((index >= 1) & (index <= n) & hit, index - 1, -1).astype(np.int64)

    # model coordinates: back-project the planar depth at pixel centres
    pts_c = backproject(depth, K)
    xyz = np.zeros((H, W, 3))
    nocs = np.zeros((H, W, 3))
    masks_visib = np.zeros((n, H, W), bool)
    masks = np.zeros((n, H, W), bool)
    infos = []
    for k, ip in enumerate(plan.instances):
        T = plan.T_m2c(k)
        R, t = T[:3, :3], T[:3, 3]
        mv = inst == k
        masks_visib[k] = mv
        p_m = (pts_c[mv] - t) @ R  # R^T (p - t)
        xyz[mv] = p_m
        m = meshes[ip.obj_index]
        nocs[mv] = nocs_from_points(p_m, m.bbox_min, m.bbox_max)
        if amodal:
            full = casters[ip.obj_index].render(T, K, H, W, with_color=False).hit
            bbox_obj = bbox_from_mask(full)
            if full.any() and (full[0].any() or full[-1].any() or full[:, 0].any() or full[:, -1].any()):
                # truncated by the image border: the amodal box needs a larger canvas
                bbox_obj = amodal_bbox(casters[ip.obj_index], T, K, H, W)
            elif not full.any():
                bbox_obj = amodal_bbox(casters[ip.obj_index], T, K, H, W)
        else:
            full, bbox_obj = mv.copy(), bbox_from_mask(mv)
        masks[k] = full
        n_all, n_vis = int(full.sum()), int(mv.sum())
        infos.append(GTInfo(bbox_obj=bbox_obj, bbox_visib=bbox_from_mask(mv), px_count_all=n_all,
                            px_count_valid=n_all, px_count_visib=n_vis,
                            visib_fract=float(n_vis / n_all) if n_all else 0.0))
    R_w2c = plan.T_w2c[:3, :3]
    nc = normal_w.astype(np.float64) @ R_w2c.T
    nc /= np.maximum(np.linalg.norm(nc, axis=-1, keepdims=True), 1e-12)
    nc[~hit] = 0.0

    # colour: box-filter the supersampled render, composite the background in linear light
    rgba = downsample(passes.rgba.astype(np.float32), s)
    rgb_lin, a = rgba[..., :3], rgba[..., 3:4]
    bg = plan.scene.get("background", {"kind": "world"})
    if bg["kind"] == "color":
        rgb_lin = rgb_lin + (1 - a) * srgb_to_linear(np.asarray(bg["color"], np.float32))
    elif bg["kind"] == "image":
        photo = background_image(bg["path"], H, W, bg.get("flip", False), bg.get("offset", (0.5, 0.5)))
        rgb_lin = rgb_lin + (1 - a) * srgb_to_linear(photo)
    rgb = to_uint8(linear_to_srgb(rgb_lin))
    return FrameLabels(rgb=rgb, depth_mm=depth, inst=inst, masks=masks, masks_visib=masks_visib,
                       xyz_m=xyz, nocs=nocs, normal_c=nc, infos=infos)
