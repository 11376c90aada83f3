"""BOP datasets (https://bop.felk.cvut.cz): typed records, reading and atomic writing.

Layout: ``ROOT/{camera.json, models/, models_info.json, SPLIT/SCENE/...}`` with
``SCENE/{rgb|gray, depth, mask, mask_visib}/`` and ``scene_camera.json``,
``scene_gt.json``, ``scene_gt_info.json``. Poses are T_m2c in mm.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry.conventions import T_m2c_to_bop, bop_to_T_m2c
from ..geometry.rotations import is_rotation
from .io import DataError, read_image, read_json, read_mask, read_rgb, write_json

ROT_ATOL = 0.03
IMG_EXTS = (".png", ".jpg", ".jpeg", ".tif")


# ---------------------------------------------------------------- records
@dataclass
class CameraInfo:
    """Dataset-wide camera.json. Intrinsics are None where only scene_camera.json has them
    (zoomed crop renders: a cam_K per image)."""

    width: int
    height: int
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    depth_scale: float = 1.0

    @property
    def has_K(self) -> bool:
        return self.fx is not None

    @property
    def K(self) -> np.ndarray:
        if not self.has_K:
            raise DataError("camera.json has no fx/fy/cx/cy: this dataset has a cam_K per image "
                            "(scene_camera.json) only")
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


@dataclass
class SceneCamera:
    """One image's scene_camera.json entry: cam_K (3, 3), depth_scale (mm per unit)."""

    cam_K: np.ndarray
    depth_scale: float = 1.0
    T_w2c: np.ndarray | None = None


@dataclass
class GTPose:
    """One scene_gt.json instance: obj_id and T_m2c (4, 4) in mm."""

    obj_id: int
    T_m2c: np.ndarray


@dataclass
class GTInfo:
    """One scene_gt_info.json instance; boxes are [x, y, w, h] in pixels (-1s when invisible)."""

    bbox_obj: list[int]
    bbox_visib: list[int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float


@dataclass
class ModelInfo:
    """models_info.json entry (mm); symmetries as 4x4 transforms / (axis, offset)."""

    obj_id: int
    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)


@dataclass
class Target:
    """test_targets_bop19.json entry."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


# ---------------------------------------------------------------- parse / serialise
def _int_key(path: Path, k: str) -> int:
    try:
        return int(k)
    except ValueError:
        raise DataError(f"{path}: key {k!r} is not an integer id") from None


def parse_T(path: Path, where: str, rec: dict) -> np.ndarray:
    """Validated T_m2c from a BOP record with cam_R_m2c / cam_t_m2c."""
    try:
        R = np.asarray(rec["cam_R_m2c"], dtype=np.float64)
        t = np.asarray(rec["cam_t_m2c"], dtype=np.float64)
    except KeyError as e:
        raise DataError(f"{path}: {where}: missing {e.args[0]}") from None
    if R.size != 9 or t.size != 3:
        raise DataError(f"{path}: {where}: cam_R_m2c needs 9 values and cam_t_m2c 3 "
                        f"(got {R.size} and {t.size})")
    # real annotations (LM-O) deviate from orthonormal by up to 1 %: accept that, reject the rest
    if not is_rotation(R.reshape(3, 3), atol=ROT_ATOL):
        raise DataError(f"{path}: {where}: cam_R_m2c is not a rotation (R R^T != I or det != 1)")
    return bop_to_T_m2c(R, t)


def read_camera(path: str | Path) -> CameraInfo:
    path = Path(path)
    d = read_json(path)
    try:
        size = int(d["width"]), int(d["height"])
    except KeyError as e:
        raise DataError(f"{path}: missing {e.args[0]}") from None
    keys = ("fx", "fy", "cx", "cy")
    have = [k for k in keys if k in d]
    if have and len(have) < 4:  # all four or none (per-image cam_K in scene_camera.json)
        raise DataError(f"{path}: has {', '.join(have)} but misses "
                        f"{', '.join(k for k in keys if k not in d)} (give all four intrinsics or none)")
    intr = [float(d[k]) for k in keys] if have else [None] * 4
    return CameraInfo(*size, *intr, float(d.get("depth_scale", 1.0)))


def write_camera(path: str | Path, cam: CameraInfo) -> None:
    d = {"depth_scale": cam.depth_scale, "height": cam.height, "width": cam.width}
    if cam.has_K:
        d.update(cx=cam.cx, cy=cam.cy, fx=cam.fx, fy=cam.fy)
    write_json(path, dict(sorted(d.items())))


def read_scene_camera(path: str | Path) -> dict[int, SceneCamera]:
    path = Path(path)
    out = {}
    for k, rec in read_json(path).items():
        im = _int_key(path, k)
        if "cam_K" not in rec:
            raise DataError(f"{path}: image {im}: missing cam_K")
        K = np.asarray(rec["cam_K"], dtype=np.float64)
        if K.size != 9:
            raise DataError(f"{path}: image {im}: cam_K needs 9 values, got {K.size}")
        T_w2c = None
        if "cam_R_w2c" in rec:
            T_w2c = bop_to_T_m2c(rec["cam_R_w2c"], rec["cam_t_w2c"])
        out[im] = SceneCamera(K.reshape(3, 3), float(rec.get("depth_scale", 1.0)), T_w2c)
    return out


def write_scene_camera(path: str | Path, cams: dict[int, SceneCamera]) -> None:
    d = {}
    for im in sorted(cams):
        c = cams[im]
        rec = {"cam_K": [float(x) for x in np.asarray(c.cam_K).reshape(-1)], "depth_scale": float(c.depth_scale)}
        if c.T_w2c is not None:
            rec["cam_R_w2c"], rec["cam_t_w2c"] = T_m2c_to_bop(c.T_w2c)
        d[str(im)] = rec
    write_json(path, d)


def read_scene_gt(path: str | Path) -> dict[int, list[GTPose]]:
    path = Path(path)
    out = {}
    for k, recs in read_json(path).items():
        im = _int_key(path, k)
        if not isinstance(recs, list):
            raise DataError(f"{path}: image {im}: expected a list of instances")
        out[im] = [GTPose(int(r["obj_id"]), parse_T(path, f"image {im} instance {i}", r))
                   for i, r in enumerate(recs)]
    return out


def write_scene_gt(path: str | Path, gts: dict[int, list[GTPose]]) -> None:
    d = {}
    for im in sorted(gts):
        recs = []
        for g in gts[im]:
            R, t = T_m2c_to_bop(g.T_m2c)
            recs.append({"cam_R_m2c": R, "cam_t_m2c": t, "obj_id": int(g.obj_id)})
        d[str(im)] = recs
    write_json(path, d)


def read_scene_gt_info(path: str | Path) -> dict[int, list[GTInfo]]:
    path = Path(path)
    out = {}
    for k, recs in read_json(path).items():
        im = _int_key(path, k)
        out[im] = [GTInfo([int(x) for x in r["bbox_obj"]], [int(x) for x in r["bbox_visib"]],
                          int(r["px_count_all"]), int(r["px_count_valid"]), int(r["px_count_visib"]),
                          float(r["visib_fract"])) for r in recs]
    return out


def write_scene_gt_info(path: str | Path, infos: dict[int, list[GTInfo]]) -> None:
    write_json(path, {str(im): [{"bbox_obj": [int(x) for x in i.bbox_obj],
                                 "bbox_visib": [int(x) for x in i.bbox_visib],
                                 "px_count_all": int(i.px_count_all), "px_count_valid": int(i.px_count_valid),
                                 "px_count_visib": int(i.px_count_visib),
                                 "visib_fract": float(i.visib_fract)} for i in infos[im]]
                          for im in sorted(infos)})


def read_models_info(path: str | Path) -> dict[int, ModelInfo]:
    path = Path(path)
    out = {}
    for k, r in read_json(path).items():
        oid = _int_key(path, k)
        try:
            sd = [np.asarray(s, dtype=np.float64).reshape(4, 4) for s in r.get("symmetries_discrete", [])]
            sc = [(np.asarray(s["axis"], dtype=np.float64), np.asarray(s["offset"], dtype=np.float64))
                  for s in r.get("symmetries_continuous", [])]
            info = ModelInfo(oid, float(r["diameter"]),
                             np.array([r["min_x"], r["min_y"], r["min_z"]], dtype=np.float64),
                             np.array([r["size_x"], r["size_y"], r["size_z"]], dtype=np.float64), sd, sc)
        except (KeyError, ValueError, TypeError) as e:
            raise DataError(f"{path}: object {oid}: bad entry ({e})") from None
        # every ADD(-S) threshold is a fraction of the diameter: 0, negative or NaN would score
        # exact poses 0 % (or anything 100 %) without a word
        if not (np.isfinite(info.diameter) and info.diameter > 0):
            raise DataError(f"{path}: object {oid}: diameter {info.diameter} is not a positive number (mm)")
        if not (np.isfinite(info.min_xyz).all() and np.isfinite(info.size_xyz).all() and (info.size_xyz >= 0).all()):
            raise DataError(f"{path}: object {oid}: min_x/y/z and size_x/y/z must be finite, sizes >= 0 "
                            f"(got min {info.min_xyz.tolist()}, size {info.size_xyz.tolist()})")
        out[oid] = info
    return out


def model_info_record(info: ModelInfo) -> dict:
    """The models_info.json dict of one entry."""
    rec = {"diameter": float(info.diameter)}
    for ax, lo, sz in zip("xyz", info.min_xyz, info.size_xyz):
        rec[f"min_{ax}"] = float(lo)
        rec[f"size_{ax}"] = float(sz)
    if info.symmetries_discrete:
        rec["symmetries_discrete"] = [[float(x) for x in np.asarray(s).reshape(-1)] for s in info.symmetries_discrete]
    if info.symmetries_continuous:
        rec["symmetries_continuous"] = [{"axis": [float(x) for x in a], "offset": [float(x) for x in o]}
                                        for a, o in info.symmetries_continuous]
    return rec


def write_models_info(path: str | Path, infos: dict[int, ModelInfo]) -> None:
    write_json(path, {str(k): model_info_record(infos[k]) for k in sorted(infos)})


def read_targets(path: str | Path) -> list[Target]:
    path = Path(path)
    try:
        return [Target(int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]), int(r["inst_count"]))
                for r in read_json(path)]
    except (KeyError, TypeError) as e:
        raise DataError(f"{path}: bad target entry ({e})") from None


# ---------------------------------------------------------------- datasets
class BopScene:
    """One scene folder. Image ids come from scene_camera.json. Its photos must have the size of the
    dataset's camera.json (``camera_path``; default ``DATASET/camera.json`` of ``DATASET/SPLIT/SCENE``,
    where there is one): a photo of another size raises :class:`DataError` naming it."""

    def __init__(self, path: str | Path, scene_id: int | None = None, camera_path: str | Path | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError(f"{self.path}: scene folder not found")
        self.scene_id = int(self.path.name) if scene_id is None else scene_id
        self.camera_path = Path(camera_path) if camera_path is not None else self.path.parent.parent / "camera.json"
        self._size: tuple[int, int] | None | bool = False  # (width, height) of camera.json, read when needed
        self.cameras = read_scene_camera(self.path / "scene_camera.json")
        gt_p, info_p = self.path / "scene_gt.json", self.path / "scene_gt_info.json"
        self._gt_path = gt_p
        self._gt: dict[int, list[GTPose]] | None = None
        self.gt_info: dict[int, list[GTInfo]] | None = read_scene_gt_info(info_p) if info_p.is_file() else None

    @property
    def gt(self) -> dict[int, list[GTPose]]:
        """Ground-truth poses (read lazily: self-supervised code must not touch them)."""
        if self._gt is None:
            if not self._gt_path.is_file():
                raise DataError(f"{self._gt_path}: file not found (this scene has no ground truth)")
            self._gt = read_scene_gt(self._gt_path)
            missing = sorted(set(self._gt) - set(self.cameras))
            if missing:
                raise DataError(f"{self._gt_path}: image ids {missing[:5]} have no camera in "
                                f"{self.path / 'scene_camera.json'}")
        return self._gt

    @property
    def image_ids(self) -> list[int]:
        return sorted(self.cameras)

    def camera(self, im_id: int) -> SceneCamera:
        if im_id not in self.cameras:
            raise DataError(f"{self.path / 'scene_camera.json'}: no camera for image {im_id}")
        return self.cameras[im_id]

    def _find(self, folders: tuple[str, ...], stem: str) -> Path:
        for f in folders:
            for ext in IMG_EXTS:
                p = self.path / f / f"{stem}{ext}"
                if p.is_file():
                    return p
        raise DataError(f"{self.path}: no image {stem} in {'/, '.join(folders)}/")

    def rgb_path(self, im_id: int) -> Path:
        return self._find(("rgb", "gray"), f"{im_id:06d}")

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) of the dataset's camera.json, None without one."""
        if self._size is False:
            self._size = None
            if self.camera_path.is_file():
                cam = read_camera(self.camera_path)
                self._size = (cam.width, cam.height)
        return self._size

    def check_size(self, path: Path, img: np.ndarray) -> np.ndarray:
        """``img`` (read from ``path``) if it has camera.json's size, else a :class:`DataError` naming both:
        the intrinsics (cam_K) are of that size, and every stage would learn from the wrong pixels."""
        size = self.image_size
        if size is not None and (img.shape[1], img.shape[0]) != size:
            raise DataError(f"{path}: {img.shape[1]} x {img.shape[0]} pixels, the dataset's camera.json says "
                            f"{size[0]} x {size[1]} ({self.camera_path}), the size the intrinsics are for")
        return img

    def rgb(self, im_id: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB (grey datasets are expanded); of camera.json's size, else a DataError."""
        p = self.rgb_path(im_id)
        return self.check_size(p, read_rgb(p))

    def has_depth(self, im_id: int) -> bool:
        try:
            self._find(("depth",), f"{im_id:06d}")
            return True
        except DataError:
            return False

    def depth_mm(self, im_id: int) -> np.ndarray:
        """(H, W) float64 depth in mm (0 = invalid)."""
        p = self._find(("depth",), f"{im_id:06d}")
        d = self.check_size(p, read_image(p))
        return d.astype(np.float64) * self.camera(im_id).depth_scale

    def mask(self, im_id: int, gt_idx: int, visib: bool = True) -> np.ndarray:
        folder = "mask_visib" if visib else "mask"
        p = self.path / folder / f"{im_id:06d}_{gt_idx:06d}.png"
        return read_mask(p)


class BopDataset:
    """A BOP dataset root: models, models_info and split/scene folders."""

    def __init__(self, root: str | Path, models_dir: str = "models"):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: dataset folder not found")
        self.models_dir = self.root / models_dir
        mi = self.models_dir / "models_info.json"
        self.models_info: dict[int, ModelInfo] = read_models_info(mi) if mi.is_file() else {}
        cam = self.root / "camera.json"
        self.camera: CameraInfo | None = read_camera(cam) if cam.is_file() else None

    def model_path(self, obj_id: int) -> Path:
        p = self.models_dir / f"obj_{obj_id:06d}.ply"
        if not p.is_file():
            raise DataError(f"{p}: model of object {obj_id} not found")
        return p

    def scene(self, scene_id: int, split: str = "test") -> BopScene:
        return BopScene(self.root / split / f"{scene_id:06d}", scene_id, self.root / "camera.json")

    def scene_ids(self, split: str = "test") -> list[int]:
        d = self.root / split
        if not d.is_dir():
            raise DataError(f"{d}: split folder not found")
        return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())

    def targets(self, name: str = "test_targets_bop19.json") -> list[Target]:
        return read_targets(self.root / name)
