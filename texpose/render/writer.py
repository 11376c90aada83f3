"""BOP chunk writer with per-frame atomic files and done markers (resumable).

Layout of a chunk (one per shard): ``rgb/``, ``depth/`` (uint16, depth_mm =
value x depth_scale), ``mask/`` and ``mask_visib/`` (``{im:06d}_{k:06d}.png``),
``coords/{im:06d}.exr`` (channels ``x y z`` model mm, ``nocs.r nocs.g nocs.b``,
``normal.x normal.y normal.z`` camera frame, ``inst`` target index or -1,
``depth`` mm), optional ``depth_exr/``, and scene_camera.json, scene_gt.json,
scene_gt_info.json. Every file is written atomically; a frame counts as done
only when ``.done/{im:06d}.json`` (written last) exists, so a killed job leaves
no frame half-labelled and resumes where it stopped. The marker records the size
of each of the frame's files: a resume renders a frame again whose files were
deleted, truncated or replaced since (:meth:`ChunkWriter.frame_problem`).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..data.bop import (GTInfo, GTPose, SceneCamera, write_scene_camera, write_scene_gt,
                        write_scene_gt_info)
import cv2

from ..data.io import read_json, write_bytes, write_exr, write_image, write_json
from ..geometry.conventions import T_m2c_to_bop
from .labels import FrameLabels
from .plan import FramePlan
from .spec import RenderSettings

FOLDERS = ("rgb", "depth", "mask", "mask_visib", "coords", "depth_exr")
MARKERS = "[0-9]*.json"  # done markers {im:06d}.json; not the hidden temporary files of their atomic writes


def done_markers(done_dir: Path) -> list[Path]:
    """The frames' done markers in ``done_dir`` (sorted), without a killed or ongoing write's temporary file."""
    return sorted(done_dir.glob(MARKERS)) if done_dir.is_dir() else []


class ChunkWriter:
    """Writes the frames of one BOP chunk (scene folder). ``check_files``: a frame is done when its marker
    exists and its files are as the marker records them (False: the marker alone, for a Ray task whose
    chunk holds the markers of frames the driver has, not their files)."""

    def __init__(self, chunk_dir: str | Path, settings: RenderSettings, check_files: bool = True):
        self.dir = Path(chunk_dir)
        self.s = settings
        self.check_files = check_files
        self.done_dir = self.dir / ".done"
        self.done_dir.mkdir(parents=True, exist_ok=True)

    def marker(self, im_id: int) -> Path:
        return self.done_dir / f"{im_id:06d}.json"

    def is_done(self, im_id: int) -> bool:
        if not self.marker(im_id).is_file():
            return False
        return not self.check_files or self.frame_problem(im_id) is None

    def frame_files(self, im_id: int, n_instances: int) -> list[str]:
        """The files (relative to the chunk) a frame of ``n_instances`` targets has at these settings."""
        s = self.s
        out = [f"rgb/{im_id:06d}.{'jpg' if s.rgb_format == 'jpg' else 'png'}", f"depth/{im_id:06d}.png"]
        for k in range(n_instances):
            out += [f"mask/{im_id:06d}_{k:06d}.png", f"mask_visib/{im_id:06d}_{k:06d}.png"]
        if s.coords:
            out.append(f"coords/{im_id:06d}.exr")
        if s.depth_exr:
            out.append(f"depth_exr/{im_id:06d}.exr")
        return out

    def frame_problem(self, im_id: int) -> str | None:
        """Why the frame with a done marker is not complete (a file deleted, truncated or replaced since it
        was written; an unreadable marker), or None. Cheap: one stat per file (markers of earlier versions,
        without sizes: PNG and JPEG files must end as those formats end)."""
        m = self.marker(im_id)
        try:
            rec = json.loads(m.read_text())
            files = rec.get("files")
            if files is None:  # a marker of an earlier version: the files its record implies
                files = dict.fromkeys(self.frame_files(im_id, len(rec["scene_gt"])))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return f"{m}: unreadable done marker"
        for rel, size in files.items():
            p = self.dir / rel
            try:
                n = p.stat().st_size
            except OSError:
                return f"{p}: missing"
            if size is not None and n != size:
                return f"{p}: {n} bytes, {size} when it was written (truncated or replaced)"
            if size is None and not _ends_well(p, n):
                return f"{p}: truncated"
        return None

    def write_frame(self, plan: FramePlan, lab: FrameLabels, render_s: float = 0.0) -> None:
        im, s = plan.im_id, self.s
        files = self.frame_files(im, len(plan.instances))
        write_image(self.dir / files[0], lab.rgb, jpeg_quality=s.jpeg_quality)
        d = np.round(lab.depth_mm / s.depth_scale)
        _png(self.dir / "depth" / f"{im:06d}.png", np.clip(d, 0, 65535).astype(np.uint16))
        for k in range(len(plan.instances)):
            _png(self.dir / "mask" / f"{im:06d}_{k:06d}.png", lab.masks[k].astype(np.uint8) * 255)
            _png(self.dir / "mask_visib" / f"{im:06d}_{k:06d}.png", lab.masks_visib[k].astype(np.uint8) * 255)
        if s.coords:
            ch = {"x": lab.xyz_m[..., 0], "y": lab.xyz_m[..., 1], "z": lab.xyz_m[..., 2],
                  "nocs.r": lab.nocs[..., 0], "nocs.g": lab.nocs[..., 1], "nocs.b": lab.nocs[..., 2],
                  "normal.x": lab.normal_c[..., 0], "normal.y": lab.normal_c[..., 1],
                  "normal.z": lab.normal_c[..., 2], "inst": lab.inst.astype(np.float32),
                  "depth": lab.depth_mm}
            write_exr(self.dir / "coords" / f"{im:06d}.exr", ch)
        if s.depth_exr:
            write_exr(self.dir / "depth_exr" / f"{im:06d}.exr", {"Z": lab.depth_mm})
        gt = []
        for k, ip in enumerate(plan.instances):
            R, t = T_m2c_to_bop(plan.T_m2c(k))
            gt.append({"cam_R_m2c": R, "cam_t_m2c": t, "obj_id": int(ip.obj_id)})
        info = [vars(i) for i in lab.infos]
        cam_R_w2c, cam_t_w2c = T_m2c_to_bop(plan.T_w2c)
        rec = {"frame": plan.frame, "im_id": im, "render_s": render_s,
               "scene_camera": {"cam_K": [float(x) for x in np.asarray(plan.cam_K).reshape(-1)],
                                "depth_scale": float(s.depth_scale), "cam_R_w2c": cam_R_w2c,
                                "cam_t_w2c": cam_t_w2c, "width": plan.width, "height": plan.height},
                "scene_gt": gt, "scene_gt_info": info,
                "scene": {k: v for k, v in plan.scene.items() if k in ("recipe", "background", "world", "distractors", "physics")},
                "files": {rel: (self.dir / rel).stat().st_size for rel in files}}  # what a resume checks
        write_json(self.marker(im), rec, indent=None)  # last: marks the frame complete

    def finalize(self) -> int:
        """Merge the done records into the chunk's BOP JSON files and delete files of
        frames that never completed. Returns the number of complete frames."""
        recs = {}
        for p in done_markers(self.done_dir):
            r = read_json(p)
            recs[int(r["im_id"])] = r
        for p in self.done_dir.glob(".*"):  # a marker's temporary file of a killed write
            p.unlink(missing_ok=True)
        cams, gts, infos = {}, {}, {}
        for im, r in recs.items():
            sc = r["scene_camera"]
            T_w2c = np.eye(4)
            T_w2c[:3, :3] = np.asarray(sc["cam_R_w2c"]).reshape(3, 3)
            T_w2c[:3, 3] = sc["cam_t_w2c"]
            cams[im] = SceneCamera(np.asarray(sc["cam_K"]).reshape(3, 3), sc["depth_scale"], T_w2c)
            gts[im] = [GTPose(g["obj_id"], _T(g)) for g in r["scene_gt"]]
            infos[im] = [GTInfo(**i) for i in r["scene_gt_info"]]
        write_scene_camera(self.dir / "scene_camera.json", cams)
        write_scene_gt(self.dir / "scene_gt.json", gts)
        write_scene_gt_info(self.dir / "scene_gt_info.json", infos)
        for f in FOLDERS:
            d = self.dir / f
            if not d.is_dir():
                continue
            for p in d.iterdir():
                stem = p.name.split(".")[0]
                if p.name.startswith("."):  # a temporary file of a killed write
                    p.unlink(missing_ok=True)
                    continue
                try:
                    im = int(stem.split("_")[0])
                except ValueError:
                    continue
                if im not in recs:
                    p.unlink(missing_ok=True)
        return len(recs)


def incomplete_frames(chunk: Path, settings: RenderSettings) -> dict[int, str]:
    """The frames of ``chunk`` with a done marker whose files are not complete (im_id -> why)."""
    if not (chunk / ".done").is_dir():
        return {}
    w = ChunkWriter(chunk, settings)
    out = {}
    for m in done_markers(w.done_dir):
        try:
            im = int(m.stem)
        except ValueError:
            continue
        why = w.frame_problem(im)
        if why is not None:
            out[im] = why
    return out


#: how a complete file of each format ends (PNG: the IEND chunk; JPEG: the end-of-image marker)
_TRAILERS = {".png": b"IEND\xaeB`\x82", ".jpg": b"\xff\xd9", ".jpeg": b"\xff\xd9"}


def _ends_well(p: Path, size: int) -> bool:
    """Whether a file of ``size`` bytes ends as its format ends (a truncated PNG or JPEG does not); others:
    non-empty."""
    tail = _TRAILERS.get(p.suffix.lower())
    if tail is None:
        return size > 0
    try:
        with open(p, "rb") as f:
            f.seek(max(0, size - len(tail)))
            return f.read() == tail
    except OSError:
        return False


def _png(path: Path, arr: np.ndarray) -> None:
    """Single-channel PNG, atomically, with fast compression (label maps compress well anyway)."""
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError(f"{path}: cannot encode {arr.shape} {arr.dtype} as PNG")
    write_bytes(path, buf.tobytes())


def _T(g: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
    T[:3, 3] = g["cam_t_m2c"]
    return T
