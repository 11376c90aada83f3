"""Wide-reach render-and-compare search of a predicted pose against its photo, with the CAD colours.

The per-view refinement of the texture learner (texpose.texture.poses) follows gradients, so it only
corrects poses within a few degrees; an estimator trained on renders may be 15-20 deg off on photos whose
texture differs from the CAD's. This search scores many candidate poses around the prediction by how well
the CAD model's colours, ray cast at the candidate, correlate with the photo inside the predicted visible
mask, and keeps the best one:

- candidates: rotations R = exp(w) R0 with w uniform in a ball of ``reach_deg`` (the coarse stage), then
  ``fine_candidates`` rotations within ``fine_deg`` of each of the ``keep`` best (the fine stage), and at
  the end the depth scaled by ``depth_steps``; each candidate also tries every image shift within
  ``shift_px`` (the translation parallel to the image), so no stage needs the translation right;
- score: zero-normalised cross-correlation (ZNCC) per colour channel between the CAD colours and the
  photo, averaged over the channels (ZNCC ignores each channel's gain and offset, so the CAD's colour
  cast, washed-out saturation and the photo's light level do not matter, only the pattern), plus
  ``w_iou`` x the IoU of the candidate's silhouette with the mask (the outline; where occluders hide the
  object, the mask is the visible part, so hidden pixels neither pull the pose nor count against it);
- guard: the initial pose is a candidate (no rotation, no shift), so the kept pose never scores below it;
  a pose is only moved when it gains at least ``min_gain``.

The images are scored at ``scale`` of the photo's resolution: the search is about the pattern's layout, not
its detail. Render-and-compare with 2D cues fails on textureless objects (TexPose, Chen et al. CVPR 2023,
Sec. 3.2), so this is an option of the loop's labels, on where the CAD colours carry a pattern.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry.camera import scaled_K
from ..geometry.conventions import make_T, split_T
from ..geometry.raycast import MeshRaycaster


@dataclass
class PoseSearchConfig:
    """The search's sizes; on 2 CPU cores about 2.5 s per view at the defaults (objects ~60 px wide)."""

    enabled: bool = False
    reach_deg: float = 45.0            # coarse stage: rotations within this angle of the prediction
    candidates: int = 200              # coarse rotations (uniform in the ball)
    keep: int = 3                      # best coarse rotations refined
    fine_candidates: int = 40          # rotations around each of them
    fine_deg: float = 4.0              # their spread (Gaussian rotation vector, deg per axis)
    shift_px: int = 8                  # image shifts tried, +- pixels of the photo (on a grid of 1 / scale)
    depth_steps: tuple[float, ...] = (0.9, 0.925, 0.95, 0.975, 1.025, 1.05, 1.075, 1.1)  # final stage: depth scales
    w_iou: float = 0.5                 # weight of the silhouette IoU beside the colour ZNCC
    scale: float = 0.5                 # image scale of the scoring
    min_gain: float = 0.02             # score gain below which a view keeps its prediction

    def __post_init__(self):
        errs = []
        if not 0 < self.reach_deg <= 180 or self.fine_deg < 0:
            errs.append(f"reach_deg must be in (0, 180] and fine_deg >= 0, got {self.reach_deg}, {self.fine_deg}")
        if self.candidates < 1 or self.keep < 1 or self.fine_candidates < 0 or self.shift_px < 0:
            errs.append("candidates and keep must be >= 1, fine_candidates and shift_px >= 0")
        if not 0 < self.scale <= 1 or not self.depth_steps or min(self.depth_steps) <= 0:
            errs.append(f"scale must be in (0, 1] and depth_steps positive, got {self.scale}, {self.depth_steps}")
        if errs:
            raise ValueError("invalid pose search config: " + "; ".join(errs))


@dataclass
class SearchResult:
    T_m2c: np.ndarray      # (4, 4) the kept pose (mm)
    score0: float          # the prediction's score
    score: float           # the kept pose's score
    moved: bool


class _Scorer:
    """Scores poses of one mesh against one photo and mask at a reduced scale."""

    def __init__(self, caster: MeshRaycaster, rgb: np.ndarray, mask: np.ndarray, cam_K: np.ndarray,
                 cfg: PoseSearchConfig):
        H, W = mask.shape
        self.h, self.w = max(1, round(H * cfg.scale)), max(1, round(W * cfg.scale))
        img = rgb.astype(np.float32) / 255.0 if rgb.dtype == np.uint8 else rgb.astype(np.float32)
        self.img = cv2.resize(img, (self.w, self.h), interpolation=cv2.INTER_AREA)
        self.mask = cv2.resize(mask.astype(np.float32), (self.w, self.h), interpolation=cv2.INTER_AREA) > 0.5
        self.n_mask = max(int(self.mask.sum()), 1)
        self.K = scaled_K(np.asarray(cam_K, dtype=np.float64).reshape(3, 3), self.w / W)
        r = max(0, round(cfg.shift_px * cfg.scale))
        g = np.arange(-r, r + 1)
        self.shifts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)  # (S, 2) (dv, du)
        self.caster, self.w_iou = caster, cfg.w_iou

    def __call__(self, T_m2c: np.ndarray, shifts: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Best score of the pose over the image shifts, and that shift (dv, du) in scored pixels."""
        shifts = self.shifts if shifts is None else shifts
        res = self.caster.render_window(T_m2c, self.K, self.h, self.w, with_color=True)
        if res is None:
            return -np.inf, np.zeros(2, int)
        (u0, v0, _, _), gb = res
        rr, cc = np.nonzero(gb.hit)
        if len(rr) < 8:
            return -np.inf, np.zeros(2, int)
        col = gb.color[rr, cc]                                           # (n, 3)
        y = rr[None] + v0 + shifts[:, :1]                                # (S, n)
        x = cc[None] + u0 + shifts[:, 1:]
        inside = (y >= 0) & (y < self.h) & (x >= 0) & (x < self.w)
        y, x = np.clip(y, 0, self.h - 1), np.clip(x, 0, self.w - 1)
        m = (self.mask[y, x] & inside).astype(np.float32)                # (S, n)
        cnt = m.sum(1)
        iou = cnt / (self.n_mask + len(rr) - cnt)
        a = self.img[y, x]                                               # (S, n, 3)
        wsum = np.maximum(cnt, 1.0)[:, None]
        ma = (m[..., None] * a).sum(1) / wsum                            # (S, 3)
        mb = (m[..., None] * col[None]).sum(1) / wsum
        da, db = a - ma[:, None], col[None] - mb[:, None]
        num = (m[..., None] * da * db).sum(1)
        den = np.sqrt((m[..., None] * da * da).sum(1) * (m[..., None] * db * db).sum(1)) + 1e-9
        zncc = (num / den).mean(1)
        score = np.where(cnt >= 8, zncc + self.w_iou * iou, -np.inf)
        k = int(np.argmax(score))
        return float(score[k]), shifts[k]

    def shifted(self, T_m2c: np.ndarray, dv_du: np.ndarray, depth: float = 1.0) -> np.ndarray:
        """The pose whose projected origin moved by (dv, du) scored pixels and whose depth was scaled."""
        R, t = split_T(T_m2c)
        u, v = (self.K @ t)[:2] / t[2]
        z = t[2] * depth
        u, v = u + dv_du[1], v + dv_du[0]
        t2 = np.array([(u - self.K[0, 2]) * z / self.K[0, 0], (v - self.K[1, 2]) * z / self.K[1, 1], z])
        return make_T(R, t2)


def _ball(rng: np.random.Generator, n: int, reach_deg: float) -> np.ndarray:
    """(n, 3) rotation vectors uniform in the ball of radius reach_deg (by volume)."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * (np.radians(reach_deg) * rng.uniform(0, 1, n) ** (1 / 3))[:, None]


def search_pose(caster: MeshRaycaster, rgb: np.ndarray, mask: np.ndarray, cam_K: np.ndarray, T0_m2c: np.ndarray,
                cfg: PoseSearchConfig, rng: np.random.Generator) -> SearchResult:
    """The best pose around ``T0_m2c`` (4, 4, mm) for the photo ``rgb`` (H, W, 3) and the object's visible
    ``mask`` (H, W) bool; rotations are applied in the camera frame, about the object's origin."""
    sc = _Scorer(caster, rgb, mask, cam_K, cfg)
    zero = np.zeros((1, 2), int)
    s0, _ = sc(T0_m2c, zero)
    R0, _ = split_T(T0_m2c)

    near = sc.shifts[np.abs(sc.shifts).max(1) <= 1]  # after the coarse stage: the shifts next to the found one

    def scored(R: np.ndarray, T: np.ndarray, shifts: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Score of rotation R at T's translation, and the pose with the best shift applied."""
        T = make_T(R, split_T(T)[1])
        s, sh = sc(T, shifts)
        return s, sc.shifted(T, sh)

    cands = Rotation.from_rotvec(np.concatenate([np.zeros((1, 3)), _ball(rng, cfg.candidates, cfg.reach_deg)]))
    coarse = sorted((scored(R, T0_m2c) for R in cands.as_matrix() @ R0), key=lambda c: -c[0])[:cfg.keep]
    fine = list(coarse)
    for _, T in (coarse if cfg.fine_candidates else []):
        w = rng.normal(size=(cfg.fine_candidates, 3)) * np.radians(cfg.fine_deg)
        fine += [scored(R2, T, near) for R2 in Rotation.from_rotvec(w).as_matrix() @ split_T(T)[0]]
    s_best, T_best = max(fine, key=lambda c: c[0])
    for d in cfg.depth_steps:
        s, T = scored(split_T(T_best)[0], sc.shifted(T_best, np.zeros(2), d), near)
        if s > s_best:
            s_best, T_best = s, T
    if s_best < s0 + cfg.min_gain:
        return SearchResult(np.asarray(T0_m2c, dtype=np.float64), s0, s0, False)
    return SearchResult(T_best, s0, s_best, True)


__all__ = ["PoseSearchConfig", "SearchResult", "search_pose"]
