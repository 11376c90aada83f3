"""Per-frame plans: everything random about a frame, decided in pure Python from
``(job.seed, frame)`` through ``numpy.random.SeedSequence`` (so sharding cannot
change an image), as plain data the Blender adapter applies.

World frames: random views put the first target at the world origin with its
model axes (world up = model +z); ``list``/``match`` poses use the camera frame
of the source image as the world (up = -y, the image's up).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..data.bop import GTPose, read_scene_camera, read_scene_gt
from ..geometry.camera import crop_from_bbox, project_model
from ..geometry.conventions import invert_T, make_T
from ..geometry.mesh import Mesh
from ..geometry.rotations import perturb_pose, project_to_so3
from .meshcache import load_mesh_cached
from .recipes import RecipeContext, bundled_hdris, list_images, load_recipe, sample_scene
from .spec import JobError, JobSpec


@dataclass
class InstancePlan:
    """One target instance: obj_index into job.objects, its BOP obj_id, pose in
    the world T_m2w (4, 4, mm) and material values for this frame."""

    obj_index: int
    obj_id: int
    T_m2w: np.ndarray
    roughness: float = 0.5
    metallic: float = 0.0
    specular: float = 0.5
    base_color: list[float] | None = None
    value_scale: float = 1.0
    emission: float = 0.0


@dataclass
class FramePlan:
    """A frame: image id, intrinsics of the rendered image (3, 3), size, world to
    camera T_w2c (4, 4, mm; OpenCV camera), the targets and the recipe's scene."""

    frame: int
    im_id: int
    cam_K: np.ndarray
    width: int
    height: int
    T_w2c: np.ndarray
    instances: list[InstancePlan]
    scene: dict[str, Any] = field(default_factory=dict)

    def T_m2c(self, k: int) -> np.ndarray:
        return self.T_w2c @ self.instances[k].T_m2w


def frame_rng(seed: int, frame: int) -> np.random.Generator:
    """Independent generator of one frame."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(frame)]))


def _hull_points(mesh: Mesh, n: int = 2000) -> np.ndarray:
    """Convex-hull vertices: what projects to a model's silhouette box."""
    try:
        return np.asarray(mesh.trimesh.convex_hull.vertices)
    except Exception:
        return mesh.vertices[:: max(1, len(mesh.vertices) // n)]


def read_poses(path: Path) -> dict[int, list[GTPose]]:
    """Poses per image from a BOP scene_gt.json, or from a BOP results CSV (an
    estimator's predictions; one scene per file)."""
    if path.suffix.lower() != ".csv":
        return read_scene_gt(path)
    from ..data.results import read_results

    ests = read_results(path)
    scenes = sorted({e.scene_id for e in ests})
    if len(scenes) > 1:
        raise JobError(f"{path}: estimates of several scenes {scenes[:5]}; give one scene's rows per file")
    out: dict[int, list[GTPose]] = {}
    for e in ests:
        out.setdefault(e.im_id, []).append(GTPose(e.obj_id, e.T_m2c))
    return out


def count_frames(job: JobSpec) -> int:
    """Number of frames of a job, without loading any model."""
    if job.pose.kind == "random":
        return int(job.num_frames)
    gt_path = job.resolve(job.pose.scene_gt)
    gt = read_poses(gt_path)
    ids = job.pose.im_ids if job.pose.im_ids is not None else sorted(gt)
    missing = [i for i in ids if i not in gt]
    if missing:
        raise JobError(f"{gt_path}: pose.im_ids {missing[:5]} are not in the file")
    return len(ids) if job.pose.kind == "list" else int(job.num_frames)


class Planner:
    """Turns a job and a frame index into a :class:`FramePlan` (no Blender)."""

    def __init__(self, job: JobSpec, meshes: dict[int, Mesh] | None = None,
                 mesh_cache: str | Path | None = None):
        self.job = job
        self.meshes = meshes if meshes is not None else {}
        self.hulls: dict[int, np.ndarray] = {}
        self.radius: dict[int, tuple[np.ndarray, float]] = {}
        for i, o in enumerate(job.objects):
            if i not in self.meshes:
                self.meshes[i] = load_mesh_cached(job.resolve(o.path), o.units, mesh_cache)
            m = self.meshes[i]
            self.hulls[i] = _hull_points(m)
            c = (m.bbox_min + m.bbox_max) / 2
            self.radius[i] = (c, float(np.linalg.norm(m.vertices - c, axis=1).max()))
        self.index_of = {o.obj_id: i for i, o in enumerate(job.objects)}
        self.recipe = load_recipe(str(job.resolve(job.recipe.name)) if job.recipe.name.endswith(".json")
                                  else job.recipe.name, job.recipe.params)
        self.hdris = ([Path(p) for p in bundled_hdris()] if job.recipe.bundled_hdri else []) + \
            [job.resolve(h) for h in job.recipe.hdri]
        self.images = list_images(job.resolve(job.recipe.images)) if job.recipe.images else None
        self.source_gt = self.source_cams = None
        self.source_ids: list[int] = []
        self.skipped_obj_ids: list[int] = []
        if job.pose.kind in ("list", "match"):
            gt_path, cam_path = job.resolve(job.pose.scene_gt), job.resolve(job.pose.scene_camera)
            self.source_gt = read_poses(gt_path)
            self.source_cams = read_scene_camera(cam_path)
            ids = job.pose.im_ids if job.pose.im_ids is not None else sorted(self.source_gt)
            missing = [i for i in ids if i not in self.source_gt or i not in self.source_cams]
            if missing:
                raise JobError(f"{gt_path}: image ids {missing[:5]} lack poses or cameras ({cam_path})")
            # instances of objects the job has no model for are skipped
            self.skipped_obj_ids = sorted({g.obj_id for im in ids for g in self.source_gt[im]} - set(self.index_of))
            self.source_ids = list(ids)

    # -------------------------------------------------------------- frames
    @property
    def num_frames(self) -> int:
        return len(self.source_ids) if self.job.pose.kind == "list" else int(self.job.num_frames)

    def frame(self, frame: int) -> FramePlan:
        job = self.job
        rng = frame_rng(job.seed, frame)
        K, W, H = self._camera(rng)
        if job.pose.kind == "random":
            T_w2c, insts, up = self._random_views(rng, K, W, H)
            im_id = frame
        else:
            T_w2c, insts, K, up, im_id = self._listed(rng, frame)
        for inst in insts:
            self._material(rng, inst)
        if job.crop.enabled:
            K, W, H = self._crop(rng, K, T_w2c, insts)
        T_c2w = invert_T(T_w2c)
        cam_pos, cam_axis = T_c2w[:3, 3], T_c2w[:3, 2]
        spheres, floor = [], np.inf
        for inst in insts:
            c, r = self.radius[inst.obj_index]
            R, t = inst.T_m2w[:3, :3], inst.T_m2w[:3, 3]
            spheres.append((R @ c + t, r))
            floor = min(floor, float((self.hulls[inst.obj_index] @ R.T + t).dot(up).min()))
        ctx = RecipeContext(spheres, cam_pos, cam_axis, up, floor - 0.5)
        scene = sample_scene(self.recipe, job, ctx, rng, self.hdris, self.images)
        scene["up"] = up.tolist()
        return FramePlan(frame, im_id, K, W, H, T_w2c, insts, scene)

    def _camera(self, rng) -> tuple[np.ndarray, int, int]:
        c = self.job.camera
        K = c.K.copy()
        if c.fx_range is not None:
            ratio = K[1, 1] / K[0, 0]
            K[0, 0] = rng.uniform(*c.fx_range)
            K[1, 1] = K[0, 0] * ratio
        if c.c_jitter_px > 0:
            K[:2, 2] += rng.uniform(-c.c_jitter_px, c.c_jitter_px, 2)
        return K, c.width, c.height

    def _box(self, i: int, T_m2c: np.ndarray, K: np.ndarray) -> np.ndarray:
        uv = project_model(self.hulls[i], T_m2c, K)
        return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])

    def _random_views(self, rng, K, W, H):
        rv = self.job.pose.random
        n_obj = len(self.job.objects)
        first = int(rng.integers(n_obj))
        c0, r0 = self.radius[first]
        dist = rng.uniform(*rv.distance_mm)
        el = np.radians(rng.uniform(*rv.elevation_deg))
        az = np.radians(rng.uniform(*rv.azimuth_deg))
        roll = np.radians(rng.uniform(*rv.inplane_deg))
        # camera centre on a shell around the model's box centre; look at it, world up = +z
        eye = c0 + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        z = (c0 - eye) / dist
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(z, up)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
        y = np.cross(z, x)
        R_c2w = np.stack([x, y, z], 1)
        cr, sr = np.cos(roll), np.sin(roll)
        R_c2w = R_c2w @ np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
        T_w2c = invert_T(make_T(R_c2w, eye))
        # shift the object in the image: box inside the image up to max_truncation
        box = self._box(first, T_w2c, K)
        bw, bh = box[2] - box[0], box[3] - box[1]
        tr = rv.max_truncation
        u_lo, u_hi = -box[0] - tr * bw - 0.5, W - 0.5 - box[2] + tr * bw
        v_lo, v_hi = -box[1] - tr * bh - 0.5, H - 0.5 - box[3] + tr * bh
        du = rng.uniform(u_lo, u_hi) if u_hi > u_lo else (u_lo + u_hi) / 2
        dv = rng.uniform(v_lo, v_hi) if v_hi > v_lo else (v_lo + v_hi) / 2
        t = T_w2c[:3, 3]
        zc = (T_w2c[:3, :3] @ c0 + t)[2]
        shift = np.eye(4)
        shift[:3, 3] = [du * zc / K[0, 0], dv * zc / K[1, 1], 0.0]
        T_w2c = shift @ T_w2c
        for _ in range(4):  # the shift changes the perspective a little: push the box back inside
            box = self._box(first, T_w2c, K)
            over_u = min(0.0, box[0] + tr * bw + 0.5) + max(0.0, box[2] - tr * bw - (W - 0.5))
            over_v = min(0.0, box[1] + tr * bh + 0.5) + max(0.0, box[3] - tr * bh - (H - 0.5))
            if abs(over_u) < 1e-3 and abs(over_v) < 1e-3:
                break
            zc = (T_w2c[:3, :3] @ c0 + T_w2c[:3, 3])[2]
            fix = np.eye(4)
            fix[:3, 3] = [-1.05 * over_u * zc / K[0, 0], -1.05 * over_v * zc / K[1, 1], 0.0]
            T_w2c = fix @ T_w2c
        insts = [InstancePlan(first, self.job.objects[first].obj_id, np.eye(4))]
        placed = [(c0, r0)]
        for _ in range(rv.objects_per_frame - 1):
            i = int(rng.integers(n_obj))
            ci, ri = self.radius[i]
            from scipy.spatial.transform import Rotation

            for _try in range(30):
                R = Rotation.random(random_state=rng).as_matrix()
                pos = c0 + rng.uniform(-rv.scatter_mm, rv.scatter_mm, 3) * np.array([1, 1, 0.3])
                centre = R @ ci + pos
                if all(np.linalg.norm(centre - c) > rv.spacing * (ri + r) for c, r in placed):
                    placed.append((centre, ri))
                    insts.append(InstancePlan(i, self.job.objects[i].obj_id, make_T(R, pos)))
                    break
        return T_w2c, insts, up

    def _listed(self, rng, frame: int):
        job = self.job
        if job.pose.kind == "list":
            im = self.source_ids[frame]
        else:
            im = self.source_ids[int(rng.integers(len(self.source_ids)))]
        K = self.source_cams[im].cam_K.copy()
        insts = []
        for g in self.source_gt[im]:
            if g.obj_id not in self.index_of:
                continue
            # annotated rotations can be ~1 % off orthonormal: render (and save) the nearest rotation,
            # so Blender, the ray caster and the saved pose describe the same rigid placement
            T = make_T(project_to_so3(g.T_m2c[:3, :3]), g.T_m2c[:3, 3])
            if job.pose.kind == "match":
                T = perturb_pose(T, rng, job.pose.rot_deg, job.pose.lateral_mm, job.pose.depth_frac)
            insts.append(InstancePlan(self.index_of[g.obj_id], g.obj_id, T))
        if not insts:
            raise JobError(f"{job.resolve(job.pose.scene_gt)}: image {im} has no object with a model in the job")
        # world = the source camera frame (T_w2c = I), up = image up
        im_id = im if job.pose.kind == "list" else frame
        return np.eye(4), insts, K, np.array([0.0, -1.0, 0.0]), im_id

    def _material(self, rng, inst: InstancePlan) -> None:
        m = self.job.objects[inst.obj_index].material
        inst.roughness = float(rng.uniform(*m.roughness))
        inst.metallic = float(rng.uniform(*m.metallic))
        inst.specular = float(rng.uniform(*m.specular))
        if m.kind == "pbr":
            inst.base_color = [float(x) for x in rng.uniform(0.02, 0.98, 3)]
        if m.value_jitter > 0:
            inst.value_scale = float(np.exp(rng.uniform(-m.value_jitter, m.value_jitter)))
        if m.emission[1] > 0:  # drawn only when used: plans without it keep their random numbers
            inst.emission = float(rng.uniform(*m.emission))

    def _crop(self, rng, K, T_w2c, insts):
        cs = self.job.crop
        k = min(cs.target, len(insts) - 1)
        box = self._box(insts[k].obj_index, T_w2c @ insts[k].T_m2w, K)
        w, h = box[2] - box[0], box[3] - box[1]
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        s = max(w, h)
        cx += rng.uniform(-cs.shift_jitter, cs.shift_jitter) * s
        cy += rng.uniform(-cs.shift_jitter, cs.shift_jitter) * s
        s *= cs.pad_scale * rng.uniform(1 - cs.scale_jitter, 1 + cs.scale_jitter)
        # crop_from_bbox takes a pixel box [x, y, w, h] over pixel centres
        crop = crop_from_bbox([cx - (s / cs.pad_scale - 1) / 2, cy - (s / cs.pad_scale - 1) / 2,
                               s / cs.pad_scale, s / cs.pad_scale], cs.size, cs.pad_scale)
        return crop.K(K), cs.size, cs.size
