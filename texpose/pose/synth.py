"""Ray-cast training crops: a fast, label-exact, NON-photoreal source of training data.

Each crop is ray cast (embree, texpose.geometry.raycast) straight into the zoomed
square of a random pose seen by a full-size camera: the CAD colours (vertex colours
or texture) under a random Lambertian light from the camera's side, with
``supersample`` x ``supersample`` rays per pixel averaged over the pixel's area (a
camera's pixels integrate light over their area too; point samples give
stair-cased edges that no photo has), and the exact amodal mask and model
coordinates at the S/2 x S/2 output grid's pixel centres. Random elliptic occluders
(flat colour or noise) cut the visible mask, analytically at both grids. The
background is left for the augmenter to replace: ``fg`` is the per-pixel coverage
of object + occluders (uint8, 255 = covered), so the composite has the same soft
edges as the photo of an object in front of a background. Nothing here is
photoreal: no shadows, inter-reflections or sensor model; use the Blender renderer
(texpose render) for that. It is what lets a pose estimator be trained and tested
in seconds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from ..geometry.camera import make_K, project_model
from ..geometry.conventions import make_T
from ..geometry.mesh import Mesh
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import allocentric_to_egocentric, random_rotations
from .bank import CropBank
from .crops import NocsBox, input_and_output_crops, jitter_bbox, symmetric_equivalent, xyz_targets

LM_K = make_K(572.4114, 573.57043, 325.2611, 242.04899)


@dataclass
class SynthConfig:
    """Pose and appearance sampling of ray-cast crops."""

    width: int = 640
    height: int = 480
    fx: float = 572.4114
    fy: float = 573.57043
    cx: float = 325.2611
    cy: float = 242.04899
    depth_mm: tuple[float, float] = (550.0, 1250.0)   # LM-O range of object distances
    views: str = "sphere"                            # "sphere": uniform SO(3); "upper": camera above model z = 0
    elevation_deg: tuple[float, float] = (-10.0, 90.0)  # "upper": camera elevation over the model's xy plane
    roll_deg: float = 45.0                           # "upper": in-plane rotation about the viewing ray, +-
    image_margin: float = 0.1                        # object centre kept this far from the border (x size)
    p_occluder: float = 0.5
    occluder_size: tuple[float, float] = (0.1, 0.4)   # ellipse semi-axis, x crop side
    min_visible: float = 0.3                         # drop an occluder that hides more than 1 - this
    ambient: tuple[float, float] = (0.35, 0.8)
    tint: float = 0.15                               # light colour: each channel x U(1 - tint, 1 + tint)
    supersample: int = 2                             # rays per pixel side, averaged over the pixel (1: point samples)
    # the object's look beyond the CAD's Lambert colours (real plastic is glossy, photos and Cycles renders
    # differ from the CAD in saturation and contrast): Blinn-Phong highlights in p_specular of the crops,
    # strength U(specular) and exponent U(shininess); the object's colours through gamma U(1/(1+j), 1+j)
    # and saturation U(1-j, 1+j), j = object_jitter. 0 / 0: the plain Lambert crops (and the same draws)
    p_specular: float = 0.0
    specular: tuple[float, float] = (0.2, 0.8)
    shininess: tuple[float, float] = (10.0, 80.0)
    object_jitter: float = 0.0
    # the share of the colour shown unlit, U(emission) per crop ((0, 0): all of it lit, and no draw): a texture
    # learned from photos holds their light already, and lit again it comes out darker than the photos
    emission: tuple[float, float] = (0.0, 0.0)
    zoom_shift: float = 0.25
    zoom_scale: float = 0.25
    pad_scale: float = 1.5

    @property
    def cam_K(self) -> np.ndarray:
        return make_K(self.fx, self.fy, self.cx, self.cy)


def upper_view_rotation(rng: np.random.Generator, elevation_deg=(-10.0, 90.0), roll_deg: float = 45.0) -> np.ndarray:
    """Allocentric R_m2c of a camera looking at the model centre from azimuth U(0, 360),
    elevation U(elevation_deg) over the model's xy plane (model +z up, as LineMOD and BOP's
    PBR renders), image-up along model +z, then rolled by U(-roll_deg, roll_deg)."""
    az = rng.uniform(0, 2 * np.pi)
    el = np.radians(rng.uniform(*elevation_deg))
    c = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # towards the camera
    z_c = -c
    x_c = np.cross(z_c, [0.0, 0.0, 1.0])
    n = np.linalg.norm(x_c)
    x_c = x_c / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    y_c = np.cross(z_c, x_c)
    R = np.stack([x_c, y_c, z_c])  # rows: camera axes in model coordinates = R_m2c
    roll = np.radians(rng.uniform(-roll_deg, roll_deg))
    Rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    return Rz @ R


def sample_pose(rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Rotation (uniform, or from the upper hemisphere); centre uniform in the image (minus a
    margin) at a uniform depth."""
    if cfg.views == "sphere":
        R = random_rotations(rng, 1)[0]
    elif cfg.views == "upper":
        R = upper_view_rotation(rng, cfg.elevation_deg, cfg.roll_deg)
    else:
        raise ValueError(f"SynthConfig.views must be 'sphere' or 'upper', got {cfg.views!r}")
    z = rng.uniform(*cfg.depth_mm)
    m = cfg.image_margin
    u = rng.uniform(m * cfg.width, (1 - m) * cfg.width)
    v = rng.uniform(m * cfg.height, (1 - m) * cfg.height)
    K = cfg.cam_K
    t = z * np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    if cfg.views == "upper":  # the view is defined along the ray to the object
        R = allocentric_to_egocentric(R, t)
    return make_T(R, t)


def projected_bbox(mesh: Mesh, T_m2c: np.ndarray, cam_K: np.ndarray) -> np.ndarray:
    """Amodal [x, y, w, h] of the projected vertices (pixel-centre extent)."""
    uv = project_model(mesh.vertices, T_m2c, cam_K)
    lo, hi = np.floor(uv.min(0) + 0.5), np.floor(uv.max(0) + 0.5)
    return np.array([lo[0], lo[1], hi[0] - lo[0] + 1, hi[1] - lo[1] + 1])


def _ellipse(size: int, grid_scale: float, cx, cy, a, b, ang) -> np.ndarray:
    """Boolean ellipse on a size x size grid whose pixel centres sit at input-crop
    continuous coordinates (i + 0.5) * grid_scale - 0.5."""
    g = (np.arange(size) + 0.5) * grid_scale - 0.5
    X, Y = np.meshgrid(g, g)
    c, s = np.cos(ang), np.sin(ang)
    dx, dy = X - cx, Y - cy
    return ((c * dx + s * dy) / a) ** 2 + ((-s * dx + c * dy) / b) ** 2 <= 1.0


def camera_side_light(rng: np.random.Generator) -> np.ndarray:
    """A random unit direction from the surface towards the light, in the camera frame, on the
    camera's side of the object (z < 0: the camera sits at the origin looking along +z)."""
    light = rng.normal(size=3)
    light[2] = -abs(light[2]) - 0.5
    return light / np.linalg.norm(light)


def lambert(normal_c: np.ndarray, light_c: np.ndarray) -> np.ndarray:
    """Lambert's cosine term max(0, n . l) (...,) of unit normals (..., 3) lit from the unit
    direction ``light_c`` (3,) pointing from the surface to the light, both in the camera frame."""
    return np.clip(normal_c @ light_c, 0.0, 1.0)


def supersample_K(cam_K: np.ndarray, ss: int) -> np.ndarray:
    """Intrinsics of the ``ss`` x finer grid whose ``ss`` x ``ss`` blocks tile the pixels of ``cam_K``'s
    grid (pixel centres at integers): sub-pixel centres at u - 1/2 + (j + 1/2) / ss."""
    A = np.array([[ss, 0.0, (ss - 1) / 2.0], [0.0, ss, (ss - 1) / 2.0], [0.0, 0.0, 1.0]])
    return A @ np.asarray(cam_K, dtype=np.float64)


def box_down(x: np.ndarray, ss: int) -> np.ndarray:
    """Mean over ``ss`` x ``ss`` blocks: (H * ss, W * ss, ...) -> (H, W, ...)."""
    if ss == 1:
        return x.astype(np.float64)
    H, W = x.shape[0] // ss, x.shape[1] // ss
    return x.reshape(H, ss, W, ss, *x.shape[2:]).mean(axis=(1, 3))


def render_crop(caster: MeshRaycaster, T_m2c: np.ndarray, cam_K: np.ndarray, bbox_xywh, input_size: int,
                nocs_box: NocsBox, rng: np.random.Generator, cfg: SynthConfig,
                syms: np.ndarray | None = None) -> dict:
    """One labelled crop around ``bbox_xywh`` (already jittered if wanted): rgb (S, S, 3) uint8 (the
    colour where something covers the pixel), fg (S, S) uint8 coverage, mask / mask_visib (s, s) bool
    and xyz (s, s, 3) at the output grid's pixel centres, K_crop, T_m2c (the symmetry equivalent)."""
    S, ss = input_size, max(int(cfg.supersample), 1)
    crop_in, crop_out = input_and_output_crops(bbox_xywh, S, cfg.pad_scale)
    gb = caster.render(T_m2c, supersample_K(crop_in.K(cam_K), ss), S * ss, S * ss, with_color=True)
    light = camera_side_light(rng)
    amb = rng.uniform(*cfg.ambient)
    shade = amb + (1.0 - amb) * lambert(gb.normal_c, light)
    if cfg.emission[1] > 0:
        e = rng.uniform(*cfg.emission)
        shade = e + (1.0 - e) * shade
    tint = rng.uniform(1.0 - cfg.tint, 1.0 + cfg.tint, size=3)
    color = gb.color
    if cfg.object_jitter > 0:
        j = cfg.object_jitter
        color = np.clip(color, 0, 1) ** rng.uniform(1 / (1 + j), 1 + j)
        gray = color.mean(-1, keepdims=True)
        color = gray + (color - gray) * rng.uniform(1 - j, 1 + j)
    lit = color * shade[..., None] * tint
    if cfg.p_specular > 0 and rng.uniform() < cfg.p_specular:
        half = light + np.array([0.0, 0.0, -1.0])  # towards the light plus towards the camera (at -z)
        half /= np.linalg.norm(half)
        lit = lit + rng.uniform(*cfg.specular) * lambert(gb.normal_c, half)[..., None] ** rng.uniform(*cfg.shininess)
    sub = np.where(gb.hit[..., None], np.clip(lit, 0, 1), 0.0)
    cover = gb.hit
    mask_full, xyz = xyz_targets(caster, T_m2c, cam_K, crop_out, nocs_box, syms)
    occ_out = np.zeros_like(mask_full)
    if rng.uniform() < cfg.p_occluder:
        a, b = rng.uniform(*cfg.occluder_size, size=2) * S
        # centre near the crop border so the object is partly, not fully, hidden
        side = rng.integers(4)
        p = rng.uniform(0.1, 0.9) * S
        q = rng.uniform(0.0, 0.25) * S
        cx, cy = [(p, q), (p, S - q), (q, p), (S - q, p)][side]
        ang = rng.uniform(0, np.pi)
        occ_out = _ellipse(crop_out.out_size, S / crop_out.out_size, cx, cy, a, b, ang)
        if rng.uniform() < 0.5:
            col = rng.uniform(0, 1, size=3)[None, None] * np.ones((S, S, 3))
        else:
            col = rng.uniform(0, 1, size=(S, S, 3))
        if (mask_full & ~occ_out).sum() >= cfg.min_visible * mask_full.sum():
            occ = _ellipse(S * ss, 1.0 / ss, cx, cy, a, b, ang)
            sub = np.where(occ[..., None], np.repeat(np.repeat(col, ss, 0), ss, 1), sub)
            cover = cover | occ
        else:  # it would hide too much of the object: no occluder (the random draws stay the same)
            occ_out = np.zeros_like(mask_full)
    alpha = box_down(cover.astype(np.float64), ss)
    # the colour of what covers the pixel (not premultiplied): the augmenter composites
    # fg * rgb + (1 - fg) * background, which then equals the area average over the pixel
    rgb = box_down(sub, ss) / np.maximum(alpha, 1e-6)[..., None]
    T_sym, _ = symmetric_equivalent(T_m2c, syms)
    return dict(rgb=(np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8), fg=(alpha * 255 + 0.5).astype(np.uint8),
                mask_visib=mask_full & ~occ_out, mask=mask_full, xyz=xyz, K_crop=crop_in.K(cam_K), T_m2c=T_sym)


def _one_crop(caster: MeshRaycaster, box: NocsBox, input_size: int, rng: np.random.Generator, cfg: SynthConfig,
              syms: np.ndarray | None) -> dict:
    T = sample_pose(rng, cfg)
    bbox = jitter_bbox(projected_bbox(caster.mesh, T, cfg.cam_K), rng, cfg.zoom_shift, cfg.zoom_scale)
    return render_crop(caster, T, cfg.cam_K, bbox, input_size, box, rng, cfg, syms)


def synth_crops(mesh: Mesh, n: int, input_size: int, rng: np.random.Generator, cfg: SynthConfig = SynthConfig(),
                obj_index: int = 0, syms: np.ndarray | None = None, caster: MeshRaycaster | None = None,
                progress: bool = True) -> CropBank:
    """``n`` ray-cast crops of ``mesh`` (random poses, dynamic zoom-in jitter of the box)."""
    caster = caster or MeshRaycaster(mesh)
    box = NocsBox.from_bounds(mesh.bbox_min, mesh.bbox_max)
    recs = [_one_crop(caster, box, input_size, rng, cfg, syms)
            for _ in tqdm(range(n), desc="ray-cast crops", disable=not progress, leave=False)]
    return _bank(recs, np.full(n, obj_index, np.int64))


def _bank(recs: list[dict], obj_index: np.ndarray) -> CropBank:
    return CropBank(obj_index=obj_index, **{k: np.stack([r[k] for r in recs]) for k in recs[0]})


# ---------------------------------------------------------------- many objects, many processes
_WORK: dict = {}  # per worker process: the meshes and settings of synth_bank, its (caster, NOCS box) per mesh


def _init_worker(meshes, syms, input_size, cfg, seed, boxes=None):
    _WORK.clear()
    _WORK.update(meshes=meshes, syms=syms, size=input_size, cfg=cfg, seed=seed, casters={}, boxes=boxes)


def _crop_job(item: tuple[int, int]) -> dict:
    """Crop ``k`` of object ``i``: its own generator, so a crop does not depend on the others or the workers."""
    i, k = item
    w = _WORK
    if i not in w["casters"]:
        mesh = w["meshes"][i]
        box = w["boxes"][i] if w.get("boxes") else NocsBox.from_bounds(mesh.bbox_min, mesh.bbox_max)
        w["casters"][i] = (MeshRaycaster(mesh), box)
    caster, box = w["casters"][i]
    return _one_crop(caster, box, w["size"], np.random.default_rng([w["seed"], i, k]), w["cfg"], w["syms"][i])


def synth_bank(meshes: list[Mesh], syms: list[np.ndarray | None], n: int, input_size: int, seed: int,
               cfg: SynthConfig = SynthConfig(), workers: int = 1, progress: bool = True,
               boxes: list[NocsBox] | None = None, desc: str = "ray-cast crops") -> CropBank:
    """``n`` ray-cast crops of each mesh (obj_index = its position), crop ``k`` of mesh ``i`` drawn
    from ``default_rng([seed, i, k])``: the same bank with any number of worker processes (at
    256 px one core casts ~12 crops/s, so a GPU machine's cores matter). ``boxes``: the NOCS box of
    each object's xyz targets (default: each mesh's bounds; a textured copy of a CAD model takes the
    CAD model's, which the estimator's PnP uses)."""
    items = [(i, k) for i in range(len(meshes)) for k in range(n)]
    args = (meshes, syms, input_size, cfg, seed, boxes)
    bar = dict(total=len(items), desc=desc, disable=not progress, leave=False)
    if workers <= 1:
        _init_worker(*args)
        recs = [_crop_job(it) for it in tqdm(items, **bar)]
    else:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(workers, _init_worker, args) as pool:  # fork: meshes are not re-sent
            recs = list(tqdm(pool.imap(_crop_job, items, chunksize=16), **bar))
    return _bank(recs, np.array([i for i, _ in items], np.int64))


def _stream_worker(queue, meshes, syms, input_size, cfg, seed, start, worker, workers):
    """Crops k = start + worker, start + worker + workers, ... of every object in turn, forever (until the
    parent ends it); each from ``default_rng([seed, i, k])``, as :func:`synth_bank` draws crop k."""
    _init_worker(meshes, syms, input_size, cfg, seed)
    k = start + worker
    while True:
        for i in range(len(meshes)):
            queue.put((i, _crop_job((i, k))))
        k += workers


class CropStream:
    """Fresh ray-cast crops while a model trains: ``workers`` processes cast crops ``start``, ``start`` + 1,
    ... of each object (beyond a :func:`synth_bank` of ``start`` crops per object) into a bounded queue;
    :meth:`refresh` writes what has arrived over the oldest crops of the same object in the bank. The
    crops are the same on every machine; which step sees which crop depends on the machine's speed."""

    def __init__(self, meshes: list[Mesh], syms: list[np.ndarray | None], start: int, input_size: int, seed: int,
                 cfg: SynthConfig = SynthConfig(), workers: int = 1, queue_size: int = 256):
        import multiprocessing as mp

        ctx = mp.get_context("fork")  # the meshes are not re-sent
        self.queue = ctx.Queue(queue_size)
        self.start, self.n_objects = start, len(meshes)
        self.count = np.zeros(len(meshes), np.int64)
        self.procs = [ctx.Process(target=_stream_worker, daemon=True,
                                  args=(self.queue, meshes, syms, input_size, cfg, seed, start, w, workers))
                      for w in range(workers)]
        for p in self.procs:
            p.start()

    def refresh(self, bank: CropBank, max_crops: int = 64) -> int:
        """Replace up to ``max_crops`` crops of ``bank`` (its first ``start`` x objects rows: the ray-cast
        bank, object-major) by arrived ones; returns how many."""
        import queue as q

        n = 0
        while n < max_crops:
            try:
                i, rec = self.queue.get_nowait()
            except q.Empty:
                break
            row = i * self.start + int(self.count[i] % self.start)
            for key, v in rec.items():
                getattr(bank, key)[row] = v
            self.count[i] += 1
            n += 1
        return n

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.join(timeout=5)
        self.queue.close()
