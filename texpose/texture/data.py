"""Training data of the texture learner.

- Pretraining rays (:class:`SyntheticRays`): pixel-perfect synthetic views of the CAD
  (embree G-buffers at random viewpoints: exact depth, mask and CAD colours, the labels
  a Blender render gives), or a BOP folder rendered elsewhere (rgb, depth, mask_visib).
- Real views (:class:`TextureDataset`): BOP scene images + initial pose estimates
  (never GT) + optional visible masks, cropped as the official code (square 1.5 x the
  box of the CAD silhouette at the initial pose, 128 x 128, exact crop intrinsics).
  The same :class:`~texpose.geometry.camera.ZoomCrop` maps image, masks, rays and surfel
  maps, and patches are crops of the crop (GRAF random scale), cast with embree on
  ``K_patch = A_patch @ K_crop``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..data.bop import BopDataset, BopScene, read_scene_gt
from ..data.gt_masks import bbox_from_mask
from ..data.io import DataError, read_mask
from ..data.results import read_results
from ..geometry.camera import ZoomCrop, crop_from_bbox, make_K, pixel_rays
from ..geometry.mesh import Mesh, load_mesh
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import random_rotations
from .rays import RayBatch, rays_from_gbuffer

log = logging.getLogger(__name__)


# ---------------------------------------------------------------- pretraining rays
@dataclass
class SyntheticRays:
    """A pool of labelled rays: rays, rgb (N, 3), mask (N,) bool, rgb_valid (N,) bool
    (3x3-eroded mask), depth (N,) mm (0 where no object)."""

    rays: RayBatch
    rgb: torch.Tensor
    mask: torch.Tensor
    rgb_valid: torch.Tensor
    depth: torch.Tensor

    def __len__(self) -> int:
        return len(self.rays)

    def sample(self, n: int, generator: torch.Generator) -> "SyntheticRays":
        idx = torch.randint(0, len(self), (n,), generator=generator)
        return SyntheticRays(self.rays[idx], self.rgb[idx], self.mask[idx], self.rgb_valid[idx], self.depth[idx])

    def to(self, device) -> "SyntheticRays":
        return SyntheticRays(self.rays.to(device), self.rgb.to(device), self.mask.to(device),
                             self.rgb_valid.to(device), self.depth.to(device))


def _erode(mask: np.ndarray, k: int = 3) -> np.ndarray:
    if k <= 1:
        return mask.astype(bool)
    return cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def _pool(rays: list[RayBatch], rgb, mask, valid, depth, box_lo, box_hi) -> SyntheticRays:
    from .sampler import ray_box

    r = RayBatch.cat(rays)
    out = SyntheticRays(r, torch.from_numpy(np.concatenate(rgb)).float(),
                        torch.from_numpy(np.concatenate(mask)), torch.from_numpy(np.concatenate(valid)),
                        torch.from_numpy(np.concatenate(depth)).float())
    # rays that miss the box teach nothing (zero-width bins): drop them
    _, _, ok = ray_box(r.o_m, r.d_m, torch.tensor(box_lo).float(), torch.tensor(box_hi).float())
    keep = ok | out.mask
    return SyntheticRays(out.rays[keep], out.rgb[keep], out.mask[keep], out.rgb_valid[keep], out.depth[keep])


def synthetic_views(mesh: Mesh, n_views: int, size: int, rng: np.random.Generator,
                    caster: MeshRaycaster | None = None, box_scale: float = 1.25) -> SyntheticRays:
    """Exact CAD views from uniformly random directions (object ~2/3 of the image)."""
    caster = caster or MeshRaycaster(mesh)
    c = (mesh.bbox_min + mesh.bbox_max) / 2.0
    r = float(np.linalg.norm(mesh.extent) / 2.0)
    dist = 4.0 * r
    f = size * dist / (3.0 * r)
    K = make_K(f, f, (size - 1) / 2.0, (size - 1) / 2.0)
    Rs = random_rotations(rng, n_views)
    rays, rgb, mask, valid, depth = [], [], [], [], []
    for R in Rs:
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array([0.0, 0.0, dist]) - R @ c
        gb = caster.render(T, K, size, size, with_color=True)
        rays.append(rays_from_gbuffer(gb, T, K))
        rgb.append(gb.color.reshape(-1, 3))
        mask.append(gb.hit.reshape(-1))
        valid.append(_erode(gb.hit).reshape(-1))
        depth.append(gb.depth.reshape(-1))
    lo, hi = c - box_scale * mesh.extent / 2, c + box_scale * mesh.extent / 2
    return _pool(rays, rgb, mask, valid, depth, lo, hi)


def synthetic_views_from_bop(scene_dir: str | Path, obj_id: int, crop_size: int = 128,
                             max_images: int | None = None, box_scale: float = 1.25,
                             mesh: Mesh | None = None, models_dir: str | Path | None = None) -> SyntheticRays:
    """Labelled rays from a *synthetic* BOP scene (e.g. the Blender renderer's output):
    rgb, depth (z mm), mask_visib and its (exact, synthetic) scene_gt poses.
    Crops around each instance as for real views."""
    scene = BopScene(scene_dir)
    if mesh is None:
        if models_dir is None:
            raise ValueError("synthetic_views_from_bop needs the mesh or models_dir")
        mesh = load_mesh(Path(models_dir) / f"obj_{obj_id:06d}.ply")
    rays, rgb, mask, valid, depth = [], [], [], [], []
    n = 0
    for im in scene.image_ids:
        for k, g in enumerate(scene.gt.get(im, [])):
            if g.obj_id != obj_id:
                continue
            m = scene.mask(im, k, visib=True)
            if not m.any():
                continue
            crop = crop_from_bbox(bbox_from_mask(m), crop_size)
            K = crop.K(scene.camera(im).cam_K)
            img = crop.warp(scene.rgb(im)).astype(np.float32) / 255.0
            d = crop.warp(scene.depth_mm(im).astype(np.float32), cv2.INTER_NEAREST)
            mc = crop.warp(m.astype(np.uint8), cv2.INTER_NEAREST).astype(bool) & (d > 0)
            from ..geometry.camera import pixel_rays
            o, dd = pixel_rays(K, crop_size, crop_size, g.T_m2c)
            rays.append(RayBatch(torch.from_numpy(o).float(), torch.from_numpy(dd).float(),
                                 torch.from_numpy(np.where(mc, d, 0).reshape(-1)).float(),
                                 torch.from_numpy(mc.reshape(-1))))
            rgb.append(img.reshape(-1, 3))
            mask.append(mc.reshape(-1))
            valid.append(_erode(mc).reshape(-1))
            depth.append(np.where(mc, d, 0).reshape(-1))
            n += 1
        if max_images is not None and n >= max_images:
            break
    if n == 0:
        raise DataError(f"{scene.path}: no visible instance of object {obj_id}")
    c = (mesh.bbox_min + mesh.bbox_max) / 2.0
    return _pool(rays, rgb, mask, valid, depth, c - box_scale * mesh.extent / 2, c + box_scale * mesh.extent / 2)


# ---------------------------------------------------------------- initial poses and masks
def read_initial_poses(path: str | Path, obj_id: int, scene_id: int | None = None
                       ) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """Initial poses of ``obj_id`` per image from a scene_gt-style JSON or a BOP results CSV.

    Returns ({im_id: T_m2c}, {im_id: instance index in the JSON list} (empty for CSV)).
    For a CSV the highest-scoring estimate per image is kept.
    """
    path = Path(path)
    poses, index = {}, {}
    if path.suffix.lower() == ".json":
        for im, lst in read_scene_gt(path).items():
            for k, g in enumerate(lst):
                if g.obj_id == obj_id:
                    poses[im], index[im] = g.T_m2c, k
                    break
    elif path.suffix.lower() == ".csv":
        best: dict[int, float] = {}
        for e in read_results(path):
            if e.obj_id != obj_id or (scene_id is not None and e.scene_id != scene_id):
                continue
            if e.im_id not in best or e.score > best[e.im_id]:
                best[e.im_id] = e.score
                poses[e.im_id] = e.T_m2c
    else:
        raise DataError(f"{path}: initial poses must be a scene_gt-style .json or a results .csv")
    if not poses:
        raise DataError(f"{path}: no pose of object {obj_id}")
    return poses, index


def find_mask(masks_dir: str | Path, im_id: int, inst_idx: int | None = None) -> np.ndarray:
    """Mask PNG for an image: ``{im:06d}_{k:06d}.png`` (k = instance index), ``{im:06d}.png``,
    or the only ``{im:06d}_*.png``."""
    d = Path(masks_dir)
    cands = []
    if inst_idx is not None:
        cands.append(d / f"{im_id:06d}_{inst_idx:06d}.png")
    cands.append(d / f"{im_id:06d}.png")
    for p in cands:
        if p.is_file():
            return read_mask(p)
    globbed = sorted(d.glob(f"{im_id:06d}_*.png"))
    if len(globbed) == 1:
        return read_mask(globbed[0])
    raise DataError(f"{d}: no unambiguous mask for image {im_id} (looked for "
                    f"{', '.join(p.name for p in cands)} and {im_id:06d}_*.png)")


# ---------------------------------------------------------------- real views
@dataclass
class TrainView:
    """One real training image, cropped: rgb (S, S, 3) float32 [0, 1]; mask (S, S) bool
    (eroded visible mask M); T_m2c the initial pose estimate; crop/cam_K for rays."""

    im_id: int
    rgb: np.ndarray
    mask: np.ndarray
    cam_K: np.ndarray
    crop: ZoomCrop
    T_m2c: np.ndarray
    # (S, S) bool: where the CAD covered the crop at the initial pose but the given mask did not
    # (occluders); a mask re-derived at a refined pose keeps them out (TextureDataset.masks_from_poses)
    occluded: np.ndarray | None = None
    erode: int = 3
    # (S, S) bool: the given visible mask in the crop, not eroded, where one was given (from the photo or an
    # estimator); it does not move with a refined pose, so it anchors the refinement (silhouette term, guard)
    given: np.ndarray | None = None

    @property
    def K_crop(self) -> np.ndarray:
        return self.crop.K(self.cam_K)


@dataclass
class PatchBatch:
    """B patches of P x P: rays (B*P*P, row-major per patch); rgb (B, 3, P, P) real;
    mask (B, 1, P, P) eroded M; mask_syn, rgb_syn, nocs, normal (B, *, P, P) of the CAD at
    the pose estimate; view (B,) code indices; scale (B,)."""

    rays: RayBatch
    rgb: torch.Tensor
    mask: torch.Tensor
    mask_syn: torch.Tensor
    rgb_syn: torch.Tensor
    nocs: torch.Tensor
    normal: torch.Tensor
    view: torch.Tensor
    scale: torch.Tensor

    def to(self, device) -> "PatchBatch":
        return PatchBatch(self.rays.to(device), *(getattr(self, k).to(device) for k in
                                                  ("rgb", "mask", "mask_syn", "rgb_syn", "nocs", "normal",
                                                   "view", "scale")))


class TextureDataset:
    """Real views of one object for texture learning (no GT is read here)."""

    def __init__(self, views: list[TrainView], mesh: Mesh, caster: MeshRaycaster | None = None,
                 crop_size: int = 128, masks_from_poses: bool = False):
        """``masks_from_poses``: the visible masks were derived from the initial poses (CAD
        silhouettes, z-buffers), so :meth:`set_poses` re-derives them at refined poses."""
        if not views:
            raise DataError("no training views")
        self.views = views
        self.mesh = mesh
        self.caster = caster or MeshRaycaster(mesh)
        self.crop_size = crop_size
        self.masks_from_poses = masks_from_poses
        self._pixels: dict[int, tuple[RayBatch, torch.Tensor]] = {}
        self._mask_pix: dict[int, tuple[np.ndarray, torch.Tensor]] = {}

    def mask_at(self, i: int, T_m2c: np.ndarray) -> np.ndarray:
        """View i's visible mask (S, S) re-derived at pose T_m2c: the eroded CAD silhouette in the
        crop without the pixels the initial mask showed occluded."""
        v = self.views[i]
        S = self.crop_size
        hit = self.caster.render(T_m2c, v.K_crop, S, S, with_color=False).hit
        if v.occluded is not None:
            hit = hit & ~v.occluded
        return _erode(hit, v.erode)

    def set_poses(self, poses: np.ndarray) -> None:
        """Replace every view's pose (V, 4, 4), e.g. by refined ones; masks derived from the poses
        follow them (``masks_from_poses``)."""
        for i, (v, T) in enumerate(zip(self.views, poses)):
            if self.masks_from_poses:
                v.mask = self.mask_at(i, T)
            v.T_m2c = np.asarray(T, np.float64)
        self._pixels.clear()
        self._mask_pix.clear()

    def set_mask(self, i: int, mask: np.ndarray) -> None:
        self.views[i].mask = mask
        self._pixels.pop(i, None)
        self._mask_pix.pop(i, None)

    def cast_pixels(self, i: int, pix: np.ndarray, T_m2c: np.ndarray) -> RayBatch:
        """Rays (N,) through crop pixels ``pix`` (N,) (flat indices) of view i at pose T_m2c, with
        the hit triangles' normals (for :func:`texpose.texture.poses.moved_rays`)."""
        S = self.crop_size
        o, d = pixel_rays(self.views[i].K_crop, S, S, T_m2c)
        o, d = o[pix], d[pix]
        ray, face, loc = self.caster.first_hits(o, d)
        t = np.zeros(len(pix))
        hit = np.zeros(len(pix), bool)
        n = np.zeros((len(pix), 3))
        t[ray] = loc @ T_m2c[2, :3] + T_m2c[2, 3]  # unit camera-z directions: ray parameter = depth
        hit[ray] = True
        n[ray] = self.mesh.face_normals[face]
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731
        return RayBatch(f(o), f(d), f(t), torch.from_numpy(hit), f(n))

    def __len__(self) -> int:
        return len(self.views)

    def _view_pixels(self, i: int) -> tuple[RayBatch, torch.Tensor]:
        """Rays (cast once, at the initial pose) and colours of view i's mask pixels."""
        if i not in self._pixels:
            v = self.views[i]
            S = self.crop_size
            gb = self.caster.render(v.T_m2c, v.K_crop, S, S, with_color=False)
            idx = torch.from_numpy(np.flatnonzero(v.mask.reshape(-1)))
            rays = rays_from_gbuffer(gb, v.T_m2c, v.K_crop)[idx]
            self._pixels[i] = (rays, torch.from_numpy(v.rgb.reshape(-1, 3))[idx])
        return self._pixels[i]

    def sample_pixels(self, view_idx: np.ndarray, n_per_view: int, rng: np.random.Generator,
                      poses: np.ndarray | None = None) -> tuple[RayBatch, torch.Tensor, torch.Tensor]:
        """Random full-resolution pixels inside the eroded masks M of the given views:
        rays (R,), rgb (R, 3), view index per ray (R,), R <= len(view_idx) * n_per_view
        (all None when every mask is empty). ``poses`` (len(view_idx), 4, 4): cast at these
        (with triangle normals) instead of the views' own poses (cached)."""
        rays, rgb, view = [], [], []
        for b, i in enumerate(view_idx):
            i = int(i)
            if poses is None:
                r, c = self._view_pixels(i)
                if len(r) == 0:
                    continue
                j = torch.from_numpy(rng.integers(0, len(r), n_per_view))
                rays.append(r[j])
            else:
                if i not in self._mask_pix:
                    v = self.views[i]
                    pix = np.flatnonzero(v.mask.reshape(-1))
                    self._mask_pix[i] = (pix, torch.from_numpy(v.rgb.reshape(-1, 3))[torch.from_numpy(pix)])
                pix, c = self._mask_pix[i]
                if len(pix) == 0:
                    continue
                j = rng.integers(0, len(pix), n_per_view)
                rays.append(self.cast_pixels(i, pix[j], poses[b]))
                j = torch.from_numpy(j)
            rgb.append(c[j])
            view.append(torch.full((n_per_view,), i, dtype=torch.long))
        if not rays:
            return None, None, None
        return RayBatch.cat(rays), torch.cat(rgb), torch.cat(view)

    @staticmethod
    def make_view(im_id: int, rgb: np.ndarray, cam_K: np.ndarray, T_m2c: np.ndarray, caster: MeshRaycaster,
                  mask: np.ndarray | None, crop_size: int = 128, erode: int = 3) -> TrainView | None:
        """Crop one image; ``mask`` None -> CAD silhouette at T_m2c. None if not in view."""
        H, W = rgb.shape[:2]
        gb = caster.render(T_m2c, cam_K, H, W, with_color=False)
        if not gb.hit.any():
            return None
        crop = crop_from_bbox(bbox_from_mask(gb.hit), crop_size, pad_scale=1.5)
        m = gb.hit if mask is None else np.asarray(mask).astype(bool)
        if m.shape != (H, W):
            raise DataError(f"image {im_id}: mask is {m.shape}, image is {(H, W)}")
        given = crop.warp(m.astype(np.uint8), cv2.INTER_NEAREST)
        mc = _erode(given, erode)
        occl = crop.warp((gb.hit & ~m).astype(np.uint8), cv2.INTER_NEAREST).astype(bool)
        img = crop.warp(rgb).astype(np.float32) / 255.0
        return TrainView(im_id, img, mc, np.asarray(cam_K, np.float64), crop, np.asarray(T_m2c, np.float64),
                         occl, erode, given.astype(bool) if mask is not None else None)

    @classmethod
    def from_bop(cls, root: str | Path, scene_id: int, obj_id: int, poses: dict[int, np.ndarray],
                 split: str = "test", masks: dict[int, np.ndarray] | None = None,
                 masks_dir: str | Path | None = None, mask_index: dict[int, int] | None = None,
                 crop_size: int = 128, im_ids: list[int] | None = None, progress: bool = False
                 ) -> "TextureDataset":
        """Views from a BOP scene with initial poses {im_id: T_m2c} and optional masks
        (a dict, or a folder of mask_visib-style PNGs)."""
        from tqdm import tqdm

        ds = BopDataset(root)
        scene = ds.scene(scene_id, split)
        mesh = load_mesh(ds.model_path(obj_id))
        caster = MeshRaycaster(mesh)
        ids = sorted(poses) if im_ids is None else list(im_ids)
        if masks is None and masks_dir is None:
            log.warning("no masks given: using the CAD silhouette at the initial pose as the visible mask")
        views = []
        for im in tqdm(ids, desc="texture views", disable=not progress):
            if im not in poses:
                raise DataError(f"no initial pose for image {im}")
            m = None
            if masks is not None:
                m = masks.get(im)
            elif masks_dir is not None:
                m = find_mask(masks_dir, im, (mask_index or {}).get(im))
            v = cls.make_view(im, scene.rgb(im), scene.camera(im).cam_K, poses[im], caster, m, crop_size)
            if v is None:
                log.warning("image %d: object not in view at the initial pose, skipped", im)
                continue
            views.append(v)
        return cls(views, mesh, caster, crop_size, masks_from_poses=masks is None and masks_dir is None)

    def sample_patches(self, view_idx: np.ndarray, patch: int, scale_min: float,
                       rng: np.random.Generator, scale_max: float = 1.0, poses: np.ndarray | None = None
                       ) -> PatchBatch:
        """GRAF-style patches: side s * crop_size, s ~ U(scale_min, scale_max), centred on a
        random object pixel (clamped inside the crop); bilinear resampling of the real crop.
        ``poses`` (len(view_idx), 4, 4): cast at these instead of the views' own poses."""
        S, P = self.crop_size, patch
        rays, rgb, msk, msyn, csyn, nocs, nrm, scales = [], [], [], [], [], [], [], []
        for b, i in enumerate(view_idx):
            v = self.views[int(i)]
            T = v.T_m2c if poses is None else poses[b]
            s = float(rng.uniform(scale_min, scale_max))
            L = s * S
            ys, xs = np.nonzero(v.mask) if v.mask.any() else (np.array([S // 2]), np.array([S // 2]))
            j = rng.integers(len(xs))
            lo, hi = L / 2.0 - 0.5, S - 0.5 - L / 2.0
            cx = float(np.clip(xs[j] + rng.uniform(-0.5, 0.5), lo, hi))
            cy = float(np.clip(ys[j] + rng.uniform(-0.5, 0.5), lo, hi))
            pc = ZoomCrop((cx, cy), L, P)
            K = pc.K(v.K_crop)
            gb = self.caster.render(T, K, P, P, with_color=True)
            rays.append(rays_from_gbuffer(gb, T, K))
            rgb.append(pc.warp(v.rgb))
            msk.append(pc.warp(v.mask.astype(np.float32)) > 0.5)
            msyn.append(gb.hit)
            csyn.append(gb.color)
            nocs.append(np.where(gb.hit[..., None], self.mesh.nocs(gb.xyz_m.reshape(-1, 3)).reshape(P, P, 3), 0))
            nrm.append(gb.normal_c)
            scales.append(s)
        t = lambda a: torch.from_numpy(np.stack(a).astype(np.float32))  # noqa: E731
        chw = lambda a: t(a).permute(0, 3, 1, 2).contiguous()  # noqa: E731
        return PatchBatch(RayBatch.cat(rays), chw(rgb), t(msk)[:, None], t(msyn)[:, None], chw(csyn),
                          chw(nocs), chw(nrm), torch.as_tensor(np.asarray(view_idx), dtype=torch.long),
                          torch.tensor(scales))
