"""Can the photo's outline correct noisy training poses? Two silhouette energies on LM-O (issue 26).

The texture benchmark's protocol (benchmarks/texture.py): the even-position images showing an object,
poses perturbed from GT (5 deg, lateral 5 mm, depth 2 %, the same seeds), visible masks z-buffered at
the noisy poses, 128 x 128 crops of 1.5 x the noisy box. Each view's pose alone is fitted to its photo
(no texture, Adam on :class:`texpose.texture.poses.PoseRefiner`'s corrections) by one of

* ``edge``: chamfer of the CAD silhouette's contour (re-rendered every 10 steps, its pixels' model points
  projected at the current pose) to the photo's Canny edges (distance transform truncated at ``--tau`` px);
* ``region``: PWP3D-style region energy: colour histograms (16^3 RGB) inside the silhouette eroded by 5 px
  and in a ring 6-20 px outside it at the current pose give each band pixel a foreground posterior; the
  silhouette's signed distance, from the nearest projected contour point along its normal, gives a soft
  (sigmoid) silhouette; the energy is the band's negative log likelihood.

It prints the median rotation, translation and lateral translation errors against GT every 25 steps,
and the energy at the GT poses against the noisy ones (a faithful energy is lower at GT in most views).

    python benchmarks/pose_alignment.py --objects 9,5 --energy edge
    python benchmarks/pose_alignment.py --objects 9,5 --energy region

GT poses are read here (evaluation) only.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from texpose.data.bop import BopDataset  # noqa: E402
from texpose.data.gt_masks import compute_image_masks  # noqa: E402
from texpose.geometry.mesh import load_mesh  # noqa: E402
from texpose.geometry.raycast import MeshRaycaster  # noqa: E402
from texpose.geometry.rotations import perturb_pose, rotation_error_deg  # noqa: E402
from texpose.texture.data import TextureDataset, _erode  # noqa: E402
from texpose.texture.poses import PoseRefiner  # noqa: E402

LMO = ROOT / ".." / "shared" / "data" / "lmo"


def _box(r: int) -> np.ndarray:
    return np.ones((r, r), np.uint8)


def _hist(img: np.ndarray, m: np.ndarray, nb: int = 16) -> tuple[np.ndarray, np.ndarray]:
    q = (img * (nb - 1e-6)).astype(int)
    idx = q[..., 0] * nb * nb + q[..., 1] * nb + q[..., 2]
    h = np.bincount(idx[m], minlength=nb ** 3).astype(float) + 1.0
    return h / h.sum(), idx


def _t(a) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).float()


class Views:
    """The training crops at noisy poses, their GT poses and per-view energy set-ups."""

    def __init__(self, obj: int, crop: int, seed: int):
        ds = BopDataset(LMO)
        scene = ds.scene(2, "test")
        H, W = ds.camera.height, ds.camera.width
        casters = {o: MeshRaycaster(load_mesh(ds.model_path(o))) for o in sorted(ds.models_info)}
        self.caster, self.S = casters[obj], crop
        rng = np.random.default_rng(seed + obj)  # the texture benchmark's noise
        ids = [im for im in scene.image_ids if any(g.obj_id == obj for g in scene.gt[im])]
        self.views, T_gt = [], []
        for im in ids[0::2]:
            gts = scene.gt[im]
            K = scene.camera(im).cam_K
            Tg = [g.T_m2c for g in gts]
            Tn = [perturb_pose(T, rng, 5.0, 5.0, 0.02) for T in Tg]
            k = [g.obj_id for g in gts].index(obj)
            m = compute_image_masks(casters, [g.obj_id for g in gts], Tn, K, H, W)[k].mask_visib
            v = TextureDataset.make_view(im, scene.rgb(im), K, Tn[k], self.caster, m, crop)
            if v is not None:
                self.views.append(v)
                T_gt.append(Tg[k])
        self.T_gt = np.stack(T_gt)
        self.T0 = np.stack([v.T_m2c for v in self.views])
        self.K = _t(np.stack([v.K_crop for v in self.views]))

    def errors(self, T: np.ndarray) -> tuple[float, float, float]:
        r = [rotation_error_deg(a[:3, :3], b[:3, :3]) for a, b in zip(T, self.T_gt)]
        d = T[:, :3, 3] - self.T_gt[:, :3, 3]
        return float(np.median(r)), float(np.median(np.linalg.norm(d, axis=1))), \
            float(np.median(np.linalg.norm(d[:, :2], axis=1)))

    def _sil(self, i: int, T: np.ndarray):
        v = self.views[i]
        gb = self.caster.render(T, v.K_crop, self.S, self.S, with_color=False)
        occl = v.occluded if v.occluded is not None else np.zeros_like(gb.hit)
        occl_d = cv2.dilate(occl.astype(np.uint8), _box(5)).astype(bool)
        contour = gb.hit & ~_erode(gb.hit, 3) & ~occl_d  # not where an occluder draws the outline
        return gb, occl, occl_d, contour

    def edge_setup(self, i: int, T: np.ndarray, dt: np.ndarray) -> dict:
        gb, _, _, contour = self._sil(i, T)
        return {"X": _t(gb.xyz_m[contour]), "dt": _t(dt)[None, None]}

    def region_setup(self, i: int, T: np.ndarray, band_px: int = 10) -> dict | None:
        v = self.views[i]
        gb, occl, occl_d, contour = self._sil(i, T)
        sil = gb.hit
        if not contour.any():
            return None
        inner = _erode(sil, 11) & ~occl
        su8 = sil.astype(np.uint8)
        outer = cv2.dilate(su8, _box(41)).astype(bool) & ~cv2.dilate(su8, _box(13)).astype(bool) & ~occl
        hf, idx = _hist(v.rgb, inner)
        hb, _ = _hist(v.rgb, outer)
        pf = hf[idx] / (hf[idx] + hb[idx])
        sdf = (cv2.distanceTransform((~sil).astype(np.uint8), cv2.DIST_L2, 5)
               - cv2.distanceTransform(su8, cv2.DIST_L2, 5)).astype(np.float32)  # outside positive
        gx, gy = cv2.Sobel(sdf, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(sdf, cv2.CV_32F, 0, 1, ksize=3)
        yy, xx = np.nonzero(contour)
        n = np.stack([gx[yy, xx], gy[yy, xx]], 1)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-9
        by, bx = np.nonzero((np.abs(sdf) < band_px) & ~occl_d)
        j = cKDTree(np.stack([xx, yy], 1)).query(np.stack([bx, by], 1))[1]
        return {"X": _t(gb.xyz_m[yy, xx]), "n": _t(n[j]), "j": torch.from_numpy(j),
                "x": _t(np.stack([bx, by], 1)), "pf": _t(pf[by, bx])}

    def project(self, i: int, X: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        uv = (X @ R.T + t) @ self.K[i].T
        return uv[:, :2] / uv[:, 2:3]  # pixel centres at integers (texpose.geometry.camera)


def edge_maps(views: Views, tau: float) -> list[np.ndarray]:
    out = []
    for v in views.views:
        g = cv2.GaussianBlur(cv2.cvtColor((v.rgb * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY), (3, 3), 0)
        e = cv2.Canny(g, 50, 150)
        out.append(np.minimum(cv2.distanceTransform((e == 0).astype(np.uint8), cv2.DIST_L2, 5), tau))
    return out


def energy(views: Views, i: int, s: dict, R: torch.Tensor, t: torch.Tensor, kind: str, tau: float
           ) -> torch.Tensor:
    p = views.project(i, s["X"], R, t)
    if kind == "edge":
        g = (p + 0.5) / views.S * 2 - 1  # grid_sample, align_corners=False: -1 is pixel 0's left edge
        d = torch.nn.functional.grid_sample(s["dt"], g[None, None], align_corners=False,
                                            padding_mode="border")[0, 0, 0]
        return (d ** 2).mean() / tau ** 2
    phi = (s["n"] * (p[s["j"]] - s["x"])).sum(-1)  # signed distance, inside positive
    H = torch.sigmoid(phi)
    return -torch.log(H * s["pf"] + (1 - H) * (1 - s["pf"]) + 1e-6).mean()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default="9,5")
    ap.add_argument("--energy", choices=("edge", "region"), default="region")
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--lr-rot", type=float, default=3e-3)
    ap.add_argument("--lr-trans", type=float, default=1e-3)
    ap.add_argument("--tau", type=float, default=6.0, help="edge: distance truncation (px)")
    ap.add_argument("--crop", type=int, default=128)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    for obj in [int(x) for x in args.objects.split(",")]:
        vw = Views(obj, args.crop, args.seed)
        V = len(vw.views)
        dts = edge_maps(vw, args.tau) if args.energy == "edge" else None

        def setups(T):
            return [vw.edge_setup(i, T[i], dts[i]) if dts is not None else vw.region_setup(i, T[i])
                    for i in range(V)]

        def energies(T) -> np.ndarray:
            S_ = setups(T)
            return np.array([np.nan if s is None else float(energy(
                vw, i, s, _t(T[i][:3, :3]), _t(T[i][:3, 3]), args.energy, args.tau)) for i, s in enumerate(S_)])

        # a faithful energy: lower at GT (set up at GT: histograms, contours) than at the noisy pose
        e_gt, e0 = energies(vw.T_gt), energies(vw.T0)
        ok = np.isfinite(e_gt) & np.isfinite(e0)
        r0, t0, l0 = vw.errors(vw.T0)
        print(f"obj {obj}: {V} views, {args.energy} energy at GT {np.nanmean(e_gt):.4f}, at the noisy poses "
              f"{np.nanmean(e0):.4f}, lower at GT in {(e_gt < e0)[ok].sum()}/{ok.sum()} views; noisy poses "
              f"{r0:.2f} deg / {t0:.1f} mm (lateral {l0:.1f} mm)", flush=True)
        ref = PoseRefiner(vw.T0)
        opt = torch.optim.Adam([{"params": [ref.rot], "lr": args.lr_rot},
                                {"params": [ref.trans], "lr": args.lr_trans}])
        tic = time.perf_counter()
        for it in range(args.iters):
            if it % 10 == 0:
                S_ = setups(ref.current())
            R, t = ref.poses_torch(torch.arange(V))
            loss = sum(energy(vw, i, s, R[i], t[i], args.energy, args.tau) for i, s in enumerate(S_)
                       if s is not None)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if (it + 1) % 25 == 0:
                r, tt, lat = vw.errors(ref.current())
                print(f"  step {it + 1}: energy {float(loss.detach()) / V:.4f}, {r:.2f} deg / {tt:.1f} mm "
                      f"(lateral {lat:.1f} mm), {time.perf_counter() - tic:.0f} s", flush=True)
        e1 = energies(ref.current())
        print(f"  energy after fitting {np.nanmean(e1):.4f} (at GT {np.nanmean(e_gt):.4f})")


if __name__ == "__main__":
    main()
