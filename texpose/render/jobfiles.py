"""What both executors share: a job's files before rendering (job.json, camera.json, run info), the shard
failure error, and reading a shard's log (the frame it was at, its last lines)."""
from __future__ import annotations

import re
from pathlib import Path

from ..data.bop import CameraInfo, write_camera
from ..data.io import write_json
from ..runinfo import write_run_info
from .spec import JobSpec, save_job
from .writer import MARKERS


class RenderError(RuntimeError):
    """A shard's Blender process failed."""


def _count_done(job: JobSpec) -> int:
    root = Path(job.out_path) / job.split
    return sum(1 for _ in root.glob(f"*/.done/{MARKERS}")) if root.is_dir() else 0


def _last_frame(log: Path) -> str:
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return "?"
    for line in reversed(lines):
        m = re.match(r"BEGIN frame (\d+) im (\d+)", line)
        if m:
            return f"frame {m.group(1)} (image id {m.group(2)})"
    return "set-up (before the first frame)"


def _tail(log: Path, n: int = 15) -> str:
    try:
        lines = [l for l in log.read_text(errors="replace").splitlines() if not l.startswith("Fra:")]
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def prepare(job: JobSpec) -> Path:
    """Validate the job, write OUT/job.json, camera.json and run_info; returns job.json."""
    job.validate()
    out = Path(job.out_path)
    out.mkdir(parents=True, exist_ok=True)
    job_path = out / "job.json"
    save_job(job, job_path)
    c = job.camera
    if job.crop.enabled:  # crops have per-image intrinsics (scene_camera.json); record the size
        write_json(out / "camera.json", {"width": job.crop.size, "height": job.crop.size,
                                         "depth_scale": job.render.depth_scale,
                                         "note": "zoomed crops: cam_K per image in scene_camera.json"})
    else:
        K = c.K
        write_camera(out / "camera.json", CameraInfo(c.width, c.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2],
                                                     job.render.depth_scale))
    write_run_info(out, "render", job, job.seed)
    return job_path

