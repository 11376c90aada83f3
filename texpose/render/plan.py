"""Per-frame plans: everything random about a frame, decided in pure Python from
``(job.seed, frame)`` through ``numpy.random.SeedSequence`` (so sharding cannot
change an image), as plain data the Blender adapter applies.

World frames: random views put the first target at the world origin with its
model axes (world up = model +z); ``list``/``match`` poses use the camera frame
of the source image as the world (up = -y, the image's up); ``physics`` scenes
have their floor at z = 0 (up = +z) and the room centred on the origin, the
targets where Blender's rigid-body simulation left them (:mod:`texpose.render.physics`).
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
from .physics import Settle, settle_scene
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


def _look(z: np.ndarray, up: np.ndarray, roll: float) -> np.ndarray:
    """(3, 3) R_c2w of an OpenCV camera looking along unit ``z``, image up towards ``up``, rolled by ``roll``
    (rad) about its axis."""
    x = np.cross(z, up)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    cr, sr = np.cos(roll), np.sin(roll)
    return np.stack([x, y, z], 1) @ np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])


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


#: the seed stream of the physics scenes' drops: (job.seed, PHYSICS_STREAM, scene index)
PHYSICS_STREAM = 0x50485953


def count_frames(job: JobSpec) -> int:
    """Number of frames of a job, without loading any model."""
    if job.pose.kind in ("random", "physics"):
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
                 mesh_cache: str | Path | None = None, settle: Settle | None = None):
        """``settle``: the rigid-body simulation of ``physics`` scenes (the Blender worker passes
        :func:`texpose.render.blender.physics.settle`)."""
        self.job = job
        self.settle = settle
        self._scenes: dict[int, tuple] = {}  # physics scenes settled so far (the last few)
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
        settled = None
        if job.pose.kind == "random":
            T_w2c, insts, up = self._random_views(rng, K, W, H)
            im_id = frame
        elif job.pose.kind == "physics":
            settled = self.physics_scene(frame // job.pose.physics.views_per_scene)
            T_w2c, insts, up = self._physics_view(rng, K, W, H, settled)
            im_id = frame
        else:
            T_w2c, insts, K, up, im_id = self._listed(rng, frame)
        # a physics scene's look (materials, room, lights) is the scene's, the same in all its views
        srng = rng if settled is None else np.random.default_rng(np.random.SeedSequence(
            [int(job.seed), PHYSICS_STREAM, frame // job.pose.physics.views_per_scene, 1]))
        for inst in sorted(insts, key=lambda x: x.obj_index) if settled is not None else insts:
            self._material(srng, inst)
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
        ph = job.pose.physics
        ctx = RecipeContext(spheres, cam_pos, cam_axis, up, floor - 0.5,
                            (ph.room_half_mm, ph.room_height_mm) if settled is not None else None)
        scene = sample_scene(self.recipe, job, ctx, srng, self.hdris, self.images)
        scene["up"] = up.tolist()
        if settled is not None:  # the simulated primitives are the distractors; the report goes with the frame
            bodies, poses, report = settled
            scene["distractors"] = [{"shape": b.shape, "T": T.tolist(),
                                     "size_mm": b.size_mm, "occluder": False, **b.material}
                                    for b, T in zip(bodies, poses) if b.obj_index < 0]
            scene["physics"] = {"scene": frame // ph.views_per_scene, **report.to_dict()}
        return FramePlan(frame, im_id, K, W, H, T_w2c, insts, scene)

    def physics_scene(self, index: int) -> tuple[list, list[np.ndarray], "object"]:
        """Physics scene ``index``: its bodies (targets and primitives), their settled poses T_m2w and the
        check's report (:func:`texpose.render.physics.settle_scene`); the same in every shard."""
        if index not in self._scenes:
            meshes = {i: m.trimesh for i, m in self.meshes.items()}  # cached views: hulls computed once a job
            self._scenes = {k: v for k, v in self._scenes.items() if k >= index - 1}  # frames come in order
            self._scenes[index] = settle_scene(meshes, self.job.pose.physics,
                                               [int(self.job.seed), PHYSICS_STREAM, int(index)], self.settle)
        return self._scenes[index]

    def _physics_view(self, rng, K, W, H, settled):
        """A camera on a shell around one settled target (``pose.random``: distance, elevation above the
        floor, azimuth, roll), kept inside the room, the target placed in the image as in random views."""
        bodies, poses, _ = settled
        rv, ph = self.job.pose.random, self.job.pose.physics
        targets = [k for k, b in enumerate(bodies) if b.obj_index >= 0]
        look = targets[int(rng.integers(len(targets)))]
        i, T0 = bodies[look].obj_index, poses[look]
        c_loc, _ = self.radius[i]
        c0 = T0[:3, :3] @ c_loc + T0[:3, 3]
        dist = rng.uniform(*rv.distance_mm)
        el = np.radians(rng.uniform(max(rv.elevation_deg[0], 5.0), max(rv.elevation_deg[1], 5.0)))
        az = np.radians(rng.uniform(*rv.azimuth_deg))
        roll = np.radians(rng.uniform(*rv.inplane_deg))
        d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        # inside the walls and under the ceiling, 50 mm clear of them
        lim = [(ph.room_half_mm - 50 - np.sign(d[a]) * c0[a]) / abs(d[a]) for a in (0, 1) if abs(d[a]) > 1e-9]
        if d[2] > 1e-9:
            lim.append((ph.room_height_mm - 50 - c0[2]) / d[2])
        dist = min([dist, *lim])
        eye = c0 + dist * d
        up = np.array([0.0, 0.0, 1.0])
        R_c2w = _look((c0 - eye) / np.linalg.norm(c0 - eye), up, roll)
        T_w2c = self._shift_into_image(rng, invert_T(make_T(R_c2w, eye)), i, T0, c0, K, W, H)
        insts = [InstancePlan(b.obj_index, self.job.objects[b.obj_index].obj_id, T)
                 for b, T in zip(bodies, poses) if b.obj_index >= 0]
        k0 = targets.index(look)  # the looked-at target first (crop.target 0 follows it)
        insts.insert(0, insts.pop(k0))
        return T_w2c, insts, up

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

    def _shift_into_image(self, rng, T_w2c, i: int, T_m2w, c_world, K, W, H) -> np.ndarray:
        """T_w2c shifted across the view so that object ``i`` at T_m2w (centre ``c_world``) projects at a
        random pixel, its box inside the image up to ``pose.random.max_truncation`` of its size."""
        rv = self.job.pose.random
        box = self._box(i, T_w2c @ T_m2w, K)
        bw, bh = box[2] - box[0], box[3] - box[1]
        tr = rv.max_truncation
        u_lo, u_hi = -box[0] - tr * bw - 0.5, W - 0.5 - box[2] + tr * bw
        v_lo, v_hi = -box[1] - tr * bh - 0.5, H - 0.5 - box[3] + tr * bh
        du = rng.uniform(u_lo, u_hi) if u_hi > u_lo else (u_lo + u_hi) / 2
        dv = rng.uniform(v_lo, v_hi) if v_hi > v_lo else (v_lo + v_hi) / 2
        t = T_w2c[:3, 3]
        zc = (T_w2c[:3, :3] @ c_world + t)[2]
        shift = np.eye(4)
        shift[:3, 3] = [du * zc / K[0, 0], dv * zc / K[1, 1], 0.0]
        T_w2c = shift @ T_w2c
        for _ in range(4):  # the shift changes the perspective a little: push the box back inside
            box = self._box(i, T_w2c @ T_m2w, K)
            over_u = min(0.0, box[0] + tr * bw + 0.5) + max(0.0, box[2] - tr * bw - (W - 0.5))
            over_v = min(0.0, box[1] + tr * bh + 0.5) + max(0.0, box[3] - tr * bh - (H - 0.5))
            if abs(over_u) < 1e-3 and abs(over_v) < 1e-3:
                break
            zc = (T_w2c[:3, :3] @ c_world + T_w2c[:3, 3])[2]
            fix = np.eye(4)
            fix[:3, 3] = [-1.05 * over_u * zc / K[0, 0], -1.05 * over_v * zc / K[1, 1], 0.0]
            T_w2c = fix @ T_w2c
        return T_w2c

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
        up = np.array([0.0, 0.0, 1.0])
        R_c2w = _look((c0 - eye) / dist, up, roll)
        T_w2c = self._shift_into_image(rng, invert_T(make_T(R_c2w, eye)), first, np.eye(4), c0, K, W, H)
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
