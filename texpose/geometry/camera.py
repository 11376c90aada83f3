"""Pinhole cameras (OpenCV convention, pixel centres at integers) and zoom-in crops.

A crop is a square of side ``scale`` pixels centred at ``center`` (continuous
coordinates), resampled to ``out_size`` x ``out_size``. Its affine map and its
intrinsics ``K_crop = A @ cam_K`` agree exactly: projecting with ``K_crop`` equals
projecting with ``cam_K`` and then applying the crop map.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .conventions import split_T
from .rotations import inverse3x3


def make_K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3x3 intrinsics."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def scaled_K(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics of the image resized by ``s`` (pixel centres at integers: u' = s (u + 0.5) - 0.5)."""
    Ks = np.array(K, dtype=np.float64).copy()
    Ks[0, 0] *= s
    Ks[1, 1] *= s
    Ks[0, 2] = s * (K[0, 2] + 0.5) - 0.5
    Ks[1, 2] = s * (K[1, 2] + 0.5) - 0.5
    return Ks


def project(pts_c: np.ndarray, cam_K: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) -> pixel coordinates (N, 2)."""
    p = np.asarray(pts_c, dtype=np.float64) @ np.asarray(cam_K, dtype=np.float64).T
    return p[:, :2] / p[:, 2:3]


def project_model(pts_m: np.ndarray, T_m2c: np.ndarray, cam_K: np.ndarray) -> np.ndarray:
    """Model-frame points (N, 3) at pose T_m2c -> pixels (N, 2)."""
    R, t = split_T(T_m2c)
    return project(np.asarray(pts_m) @ R.T + t, cam_K)


def backproject(depth: np.ndarray, cam_K: np.ndarray) -> np.ndarray:
    """Depth map (H, W) along z -> camera-frame points (H, W, 3); 0 stays 0."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    K = np.asarray(cam_K, dtype=np.float64)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth], axis=-1)


def pixel_rays(cam_K: np.ndarray, height: int, width: int,
               T_m2c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre, row-major.

    Returns origins (H*W, 3) and directions (H*W, 3) with unit z component
    (so ray parameter = depth), in the camera frame or, if ``T_m2c`` is given,
    in the model frame.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    K = np.asarray(cam_K, dtype=np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    o = np.zeros_like(d)
    if T_m2c is not None:
        R, t = split_T(T_m2c)
        # a true inverse: annotated rotations (LM-O) can be ~1 % off orthonormal, and the
        # rays must invert exactly the projection that applies R as given
        Rinv = inverse3x3(R)
        o = o + (-Rinv @ t)
        d = d @ Rinv.T
    return o, d


@dataclass(frozen=True)
class ZoomCrop:
    """Square zoom-in crop: centre (u, v) in pixels, side ``scale`` px -> ``out_size`` px."""

    center: tuple[float, float]
    scale: float
    out_size: int

    @property
    def A(self) -> np.ndarray:
        """3x3 affine map from image pixels to crop pixels (pixel-centre convention)."""
        k = self.out_size / self.scale
        x0 = self.center[0] - self.scale / 2.0
        y0 = self.center[1] - self.scale / 2.0
        # continuous [x0, x0 + s] -> [-0.5, S - 0.5]
        return np.array([[k, 0.0, -k * x0 - 0.5], [0.0, k, -k * y0 - 0.5], [0.0, 0.0, 1.0]])

    def K(self, cam_K: np.ndarray) -> np.ndarray:
        """Intrinsics of the crop."""
        return self.A @ np.asarray(cam_K, dtype=np.float64)

    def apply_points(self, uv: np.ndarray) -> np.ndarray:
        """Image pixels (N, 2) -> crop pixels (N, 2)."""
        A = self.A
        return np.asarray(uv) @ A[:2, :2].T + A[:2, 2]

    def warp(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR,
             border_value: float | tuple = 0, antialias: bool = False) -> np.ndarray:
        """Resample an image (H, W[, C]) into the crop (S, S[, C]).

        Use ``cv2.INTER_NEAREST`` for masks and label maps. ``antialias``: a photo shrunk into the
        crop is first low-passed (:meth:`prefilter_sigma`), so that each crop pixel averages the
        image over its own area as a camera pixel of the crop's size would (bilinear sampling alone
        takes 2 x 2 image pixels per crop pixel and aliases when the crop shrinks by more than 2).
        """
        S = self.out_size
        A = self.A
        sigma = self.prefilter_sigma() if antialias and interpolation != cv2.INTER_NEAREST else 0.0
        if sigma > 0:
            # blur only the window the crop reads (plus the filter's reach), not the whole photo
            H, W = image.shape[:2]
            r = int(np.ceil(3 * sigma)) + 2
            x0 = max(int(np.floor(self.center[0] - self.scale / 2)) - r, 0)
            y0 = max(int(np.floor(self.center[1] - self.scale / 2)) - r, 0)
            x1 = min(int(np.ceil(self.center[0] + self.scale / 2)) + r + 1, W)
            y1 = min(int(np.ceil(self.center[1] + self.scale / 2)) + r + 1, H)
            if x0 < x1 and y0 < y1:
                win = cv2.GaussianBlur(np.ascontiguousarray(image[y0:y1, x0:x1]), (0, 0), sigma,
                                       borderType=cv2.BORDER_REPLICATE)
                A = A @ np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
                image = win
        return cv2.warpAffine(image, A[:2], (S, S), flags=interpolation,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)

    def prefilter_sigma(self) -> float:
        """Gaussian sigma (image pixels) that turns a photo's pixels (box filters 1 px wide) into
        ones of the crop's pixel size k = scale / out_size: a box k px wide has variance k^2 / 12, so
        sqrt((k^2 - 1) / 12); 0 when the crop does not shrink the image."""
        k = self.scale / self.out_size
        return float(np.sqrt((k * k - 1.0) / 12.0)) if k > 1.0 else 0.0


def crop_from_bbox(bbox_xywh, out_size: int, pad_scale: float = 1.5,
                   max_scale: float | None = None) -> ZoomCrop:
    """Square crop around a BOP box [x, y, w, h] (pixels), side = pad_scale * max(w, h).

    The box [x, y, w, h] covers pixel centres x .. x + w - 1, so its continuous
    centre is x + (w - 1) / 2.
    """
    x, y, w, h = [float(a) for a in bbox_xywh]
    c = (x + (w - 1) / 2.0, y + (h - 1) / 2.0)
    s = pad_scale * max(w, h, 1.0)
    if max_scale is not None:
        s = min(s, max_scale)
    return ZoomCrop(center=c, scale=s, out_size=int(out_size))
