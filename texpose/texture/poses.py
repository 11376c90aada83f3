"""Per-view pose refinement inside texture learning (BARF-style, Lin et al. 2021).

Each training view i gets a learnable SE(3) correction of its initial pose T0_i (model to camera):

    R_i = Exp(omega_i) R0_i,        t_i = t0_i + z0_i * tau_i

i.e. a rotation about the object's origin in the camera frame (so it does not move the object)
and a translation in units of the view's initial depth z0 (so one step size suits every
distance: 1e-3 is 0.8 mm at 800 mm, lateral or along the viewing ray). Rays are cast with
embree at the current (detached) pose; :meth:`PoseRefiner.relative` is the differentiable
model-frame motion from that pose to T(omega, tau), the identity in value, and
:func:`moved_rays` moves the rays by it, keeping each CAD hit on the plane of its triangle
(first order in the correction), so the colour gradient moves the hit along the surface.

:func:`c2f_weights` is BARF's coarse-to-fine window over encoding levels: the early steps see a
smooth texture, whose gradient points towards the alignment from further away.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn

from ..geometry.rotations import inverse3x3
from .encoding import c2f_weights  # noqa: F401  (re-exported: BARF's window)
from .rays import RayBatch


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3). ``matrix_exp`` of the skew matrix: exact, and its
    gradient is finite at zero (kornia's axis_angle_to_rotation_matrix gives NaN there)."""
    z = torch.zeros_like(omega[..., 0])
    x, y, w = omega.unbind(-1)
    K = torch.stack([z, -w, y, w, z, -x, -y, x, z], -1).reshape(*omega.shape[:-1], 3, 3)
    return torch.linalg.matrix_exp(K)


class PoseRefiner(nn.Module):
    """Corrections of V initial poses T0 (V, 4, 4) mm; parameters ``rot`` (V, 3) rad and ``trans``
    (V, 3) in units of each view's initial depth."""

    def __init__(self, T0: np.ndarray):
        super().__init__()
        T0 = np.asarray(T0, dtype=np.float64)
        self.T0 = T0
        self.register_buffer("R0", torch.from_numpy(T0[:, :3, :3]).float())
        self.register_buffer("t0", torch.from_numpy(T0[:, :3, 3]).float())
        self.register_buffer("z0", torch.from_numpy(T0[:, 2, 3].copy()).float())
        self.rot = nn.Parameter(torch.zeros(len(T0), 3))
        self.trans = nn.Parameter(torch.zeros(len(T0), 3))

    def __len__(self) -> int:
        return len(self.T0)

    def poses_torch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """R (B, 3, 3), t (B, 3) of views ``idx`` (B,), differentiable."""
        R = so3_exp(self.rot[idx]) @ self.R0[idx]
        t = self.t0[idx] + self.z0[idx, None] * self.trans[idx]
        return R, t

    @torch.no_grad()
    def current(self) -> np.ndarray:
        """The refined poses (V, 4, 4) float64 (R0's own deviation from orthonormality is kept)."""
        dR = so3_exp(self.rot.detach().double().cpu()).numpy()
        T = self.T0.copy()
        T[:, :3, :3] = dR @ self.T0[:, :3, :3]
        T[:, :3, 3] = self.T0[:, :3, 3] + self.T0[:, 2, 3, None] * self.trans.detach().double().cpu().numpy()
        return T

    def relative(self, idx: torch.Tensor, T_cast: np.ndarray) -> torch.Tensor:
        """(B, 4, 4): model-frame points of rays cast at ``T_cast`` (B, 4, 4) -> the model frame of
        the current corrected poses, T(idx)^-1 T_cast; the identity while T_cast is the current pose."""
        R, t = self.poses_torch(idx)
        Tc = torch.as_tensor(T_cast, dtype=R.dtype, device=R.device)
        Rinv = torch.linalg.inv(R)  # a true inverse: R0 may be ~1 % off orthonormal (LM-O GT)
        M = torch.zeros((len(idx), 4, 4), dtype=R.dtype, device=R.device)
        M[:, :3, :3] = Rinv @ Tc[:, :3, :3]
        M[:, :3, 3] = (Rinv @ (Tc[:, :3, 3] - t)[..., None])[..., 0]
        M[:, 3, 3] = 1.0
        return M

    @torch.no_grad()
    def fix_gauge(self, active: torch.Tensor | None = None) -> None:
        """Remove the corrections' common motion in the model frame (to first order: the mean over the
        ``active`` views of R0^T omega and of R0^T z0 tau), from every view. Moving all views by one
        model-frame motion keeps them consistent with each other (exactly so for a symmetric shape), so
        the photometric loss barely sees it and the poses would drift together; the noise of independent
        estimates averages out over the views, so its mean is the best guess of zero."""
        a = slice(None) if active is None else active
        R0t = self.R0.transpose(1, 2)
        m_rot = (R0t @ self.rot[..., None])[..., 0][a].mean(0)
        m_tr = (R0t @ (self.z0[:, None] * self.trans)[..., None])[..., 0][a].mean(0)
        self.rot -= (self.R0 @ m_rot)
        self.trans -= (self.R0 @ m_tr) / self.z0[:, None]

    def corrections(self) -> tuple[np.ndarray, np.ndarray]:
        """Per view: rotation (deg) and translation (mm) of the refined pose from the initial one."""
        T = self.current()
        dR = T[:, :3, :3] @ inverse3x3(self.T0[:, :3, :3])
        cos = np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)
        return np.degrees(np.arccos(cos)), np.linalg.norm(T[:, :3, 3] - self.T0[:, :3, 3], axis=1)


def moved_rays(rays: RayBatch, M: torch.Tensor) -> RayBatch:
    """Rays (R,) moved by per-ray model-frame transforms M (R, 4, 4). A hit keeps its triangle:
    its depth becomes that of the moved ray through the triangle's plane (``rays.n_m``), which
    equals the cast depth where M is the identity and moves the hit point along the surface."""
    Rm, tm = M[:, :3, :3], M[:, :3, 3]
    o = (Rm @ rays.o_m[..., None])[..., 0] + tm
    d = (Rm @ rays.d_m[..., None])[..., 0]
    t_hit = rays.t_hit
    if rays.n_m is not None:
        p0 = rays.o_m + rays.t_hit[:, None] * rays.d_m  # the hit point, on its triangle (fixed)
        num = ((p0 - o) * rays.n_m).sum(-1)
        den = (d * rays.n_m).sum(-1)
        safe = rays.hit & (den.abs() > 1e-6)
        t_hit = torch.where(safe, num / torch.where(safe, den, torch.ones_like(den)), rays.t_hit)
    return RayBatch(o, d, t_hit, rays.hit, rays.n_m)


def _nearest(zero: np.ndarray):
    """For every pixel, the (y, x) of the nearest pixel where ``zero`` (S, S) bool holds: a function of
    (ys, xs) -> (N, 2)."""
    import cv2

    _, labels = cv2.distanceTransformWithLabels((~zero).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(zero)
    where = np.zeros((int(labels.max()) + 1, 2), np.int64)
    where[labels[ys, xs]] = np.stack([ys, xs], 1)
    return lambda qy, qx: where[labels[qy, qx]]


def _sample(ys: np.ndarray, xs: np.ndarray, n: int, rng: np.random.Generator):
    if len(ys) > n:
        sel = rng.choice(len(ys), n, replace=False)
        return ys[sel], xs[sel]
    return ys, xs


def silhouette_targets(hit: np.ndarray, xyz_m: np.ndarray, given: np.ndarray, allowed: np.ndarray,
                       max_points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the model's silhouette ``hit`` (S, S) at the current pose disagrees with a given *visible* mask
    (S, S), as pairs of a target pixel q (x, y) and the model point X (model frame, mm, from ``xyz_m``
    (S, S, 3)) whose projection should move there:
      missed  a mask pixel outside the silhouette: an error whatever hides what; X is the silhouette
              pixel nearest to it;
      spilled a silhouette pixel outside ``allowed`` (the mask and wherever the object may be hidden, e.g.
              the initial silhouette): q is the nearest allowed pixel.
    A silhouette pixel outside the visible mask but inside ``allowed`` may be occluded: it never moves the
    pose. Returns q (N, 2), X (N, 3) and the weight of each pair (N,) (the pixels a sampled pair stands
    for: at most ``max_points`` per side)."""
    qs, Xs, ws = [np.zeros((0, 2))], [np.zeros((0, 3))], [np.zeros(0)]
    if hit.any():
        miss = given & ~hit
        if miss.any():
            qy, qx = np.nonzero(miss)
            n = len(qy)
            qy, qx = _sample(qy, qx, max_points, rng)
            py, px = _nearest(hit)(qy, qx).T
            qs.append(np.stack([qx, qy], 1)), Xs.append(xyz_m[py, px]), ws.append(np.full(len(qy), n / len(qy)))
        spill = hit & ~allowed
        if spill.any() and allowed.any():
            py, px = np.nonzero(spill)
            n = len(py)
            py, px = _sample(py, px, max_points, rng)
            qy, qx = _nearest(allowed)(py, px).T
            qs.append(np.stack([qx, qy], 1)), Xs.append(xyz_m[py, px]), ws.append(np.full(len(py), n / len(py)))
    return (np.concatenate(qs).astype(np.float64), np.concatenate(Xs).astype(np.float64),
            np.concatenate(ws).astype(np.float64))


def silhouette_loss(R: torch.Tensor, t: torch.Tensor, K: np.ndarray, q: np.ndarray, X: np.ndarray,
                    w: np.ndarray, n_mask: int) -> torch.Tensor:
    """Sum over the pairs of :func:`silhouette_targets` (q (N, 2), X (N, 3), weights w (N,)) of the image
    distance (px) from q to X projected at the pose (R (3, 3), t (3,), differentiable) by K (3, 3), over the
    mask's pixel count ``n_mask``: the disagreeing area weighted by how far it lies off."""
    Xt = torch.as_tensor(X, dtype=R.dtype, device=R.device)
    Kt = torch.as_tensor(K, dtype=R.dtype, device=R.device)
    p = Xt @ R.T + t
    uv = (p @ Kt.T)[:, :2] / p[:, 2:3].clamp_min(1e-6)
    d = (uv - torch.as_tensor(q, dtype=R.dtype, device=R.device)).norm(dim=-1)
    return (d * torch.as_tensor(w, dtype=R.dtype, device=R.device)).sum() / max(int(n_mask), 1)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 0.0
