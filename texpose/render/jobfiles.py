"""What both executors share: a job's set-up before rendering (:func:`prepare`: job.json, camera.json, run
info, the frame count, the parsed models, workers and threads), how a Blender worker process is started,
its scratch folders, the shard failure error, and reading a shard's log (the frame it was at, its last
lines)."""
from __future__ import annotations

import logging
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..data.bop import CameraInfo, write_camera
from ..data.io import ensure_dir, write_json
from ..runinfo import write_run_info
from .shards import chunk_dir, shard_frames
from .spec import JobSpec, save_job
from .writer import MARKERS, incomplete_frames

# the folder holding the texpose package: a worker started there imports the same texpose as this process,
# installed or not (every path it is given is absolute, so this cwd changes nothing else)
PACKAGE_PARENT = Path(__file__).resolve().parents[2]
log = logging.getLogger(__name__)


class RenderError(RuntimeError):
    """A shard's Blender process failed."""


@dataclass
class PreparedJob:
    """A job ready to render: ``job_path`` (OUT/job.json, absolute), ``num_frames``, ``shards`` (those
    with frames), ``workers`` (shards at once) and ``threads`` (Blender threads per shard)."""

    job_path: Path
    num_frames: int
    shards: list[int]
    workers: int
    threads: int


def prepare(job: JobSpec, workers: int | None = None, threads: int | None = None,
            num_frames: int | None = None) -> PreparedJob:
    """Validate the job, write OUT/job.json, camera.json and the run info, count its frames (unless
    ``num_frames`` is given) and parse its models into the mesh cache once (the shards read the cache).
    ``workers`` default job.workers (at most one per shard); ``threads`` default render.threads, else the
    cores over the workers."""
    from .meshcache import load_mesh_cached, mesh_cache_dir
    from .plan import count_frames

    job.validate()
    out = ensure_dir(job.out_path)
    ensure_dir(out / "logs")
    job_path = (out / "job.json").absolute()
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
    if num_frames is None:
        num_frames = count_frames(job)
    redo = drop_incomplete_frames(job)
    if redo:
        n = sum(len(v) for v in redo.values())
        first = next(iter(next(iter(redo.values())).values()))
        log.warning("render: %d frame(s) of an earlier run marked done are incomplete and are rendered again (%s%s)",
                    n, first, "" if n == 1 else f", and {n - 1} more")
    cache = mesh_cache_dir(job)
    for o in job.objects:
        load_mesh_cached(job.resolve(o.path), o.units, cache)
    workers = max(1, min(workers or job.workers, job.shards))
    cores = len(os.sched_getaffinity(0))
    threads = threads or job.render.threads or max(1, cores // workers)
    shards = [k for k in range(job.shards) if shard_frames(num_frames, job.shards, k)]
    return PreparedJob(job_path, num_frames, shards, workers, threads)


def drop_incomplete_frames(job: JobSpec) -> dict[int, dict[int, str]]:
    """Remove the done markers of frames whose files were deleted, truncated or replaced since they were
    written (a resume trusts no marker unchecked: these frames are rendered again); returns them
    (shard -> im_id -> why)."""
    out = {}
    for k in range(job.shards):
        chunk = chunk_dir(job, k)
        bad = incomplete_frames(chunk, job.render)
        for im in bad:
            (chunk / ".done" / f"{im:06d}.json").unlink(missing_ok=True)
        if bad:
            out[k] = bad
    return out


# --------------------------------------------------------------- the worker process
def worker_command(job_path: Path, shard: int, threads: int, python: str | None = None,
                   trust_markers: bool = False) -> list[str]:
    """The command line of the Blender worker of one shard (``trust_markers``: a done marker alone marks
    its frame done, for a chunk holding markers without their files)."""
    return [python or sys.executable, "-m", "texpose.render.blender.worker", str(Path(job_path).absolute()),
            str(shard), "--threads", str(threads)] + (["--trust-markers"] if trust_markers else [])


def worker_env(threads: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """The worker's environment: ``base`` (default this process's) with its thread count; a relative
    TEXPOSE_CACHE made absolute, as the worker runs in another folder (:data:`PACKAGE_PARENT`)."""
    env = dict(os.environ if base is None else base, OMP_NUM_THREADS=str(threads), PYTHONUNBUFFERED="1")
    if env.get("TEXPOSE_CACHE"):
        env["TEXPOSE_CACHE"] = os.path.abspath(env["TEXPOSE_CACHE"])
    return env


# --------------------------------------------------------------- scratch folders of worker processes
# PREFIX{pid}_{pid namespace}_XXXX: the pid tells whether the folder's owner still runs. The namespace keeps a
# container that shares /dev/shm or /tmp with the host (docker --ipc=host) from taking the host's running
# workers, whose pids it cannot see, for dead ones
SCRATCH = "texpose_render_pid"  # a Blender worker's (its EXR passes)
RAY_SCRATCH = "texpose_ray_pid"  # a Ray task's (the shipped inputs, its shard's frames)


def scratch_root() -> Path:
    """Where Blender workers keep their scratch files: /dev/shm (memory) where writable, else the temp folder."""
    shm = Path("/dev/shm")
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())


def pid_namespace() -> int:
    """The id of this process's pid namespace (Linux), else 0."""
    try:
        return int(re.sub(r"\D", "", os.readlink("/proc/self/ns/pid")) or 0)
    except (OSError, ValueError):
        return 0


def make_scratch(root: Path | None = None, prefix: str = SCRATCH) -> Path:
    """A new scratch folder of this process, named with its pid (see :func:`remove_stale_scratch`)."""
    return Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}_{pid_namespace()}_", dir=root or scratch_root()))


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_scratch_of(pid: int, root: Path | None = None, prefix: str = SCRATCH) -> None:
    """Remove the scratch folders of process ``pid`` of this pid namespace (one that has exited)."""
    for d in (root or scratch_root()).glob(f"{prefix}{pid}_{pid_namespace()}_*"):
        shutil.rmtree(d, ignore_errors=True)


def remove_stale_scratch(root: Path | None = None, prefix: str = SCRATCH) -> list[Path]:
    """Remove the scratch folders of processes of this pid namespace that no longer run (a SIGKILL leaves
    no chance to clean up, and /dev/shm is memory); returns them. Folders of running processes are kept,
    and those of other namespaces (whose pids cannot be checked from here)."""
    removed, ns = [], pid_namespace()
    for d in (root or scratch_root()).glob(f"{prefix}*_*_*"):
        m = re.fullmatch(rf"{re.escape(prefix)}(\d+)_(\d+)_.*", d.name)
        if m and int(m.group(2)) == ns and d.is_dir() and not pid_alive(int(m.group(1))):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


# --------------------------------------------------------------- progress and logs
def count_done(job: JobSpec) -> int:
    """Frames of the job marked done."""
    root = Path(job.out_path) / job.split
    return sum(1 for _ in root.glob(f"*/.done/{MARKERS}")) if root.is_dir() else 0


def last_frame(log: Path) -> str:
    """The frame a shard's log was at: 'frame F (image id I)', or its set-up."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return "?"
    for line in reversed(lines):
        m = re.match(r"BEGIN frame (\d+) im (\d+)", line)
        if m:
            return f"frame {m.group(1)} (image id {m.group(2)})"
    return "set-up (before the first frame)"


def log_tail(log: Path, n: int = 15) -> str:
    """The last ``n`` lines of a shard's log, without Blender's per-tile progress lines."""
    try:
        lines = [l for l in log.read_text(errors="replace").splitlines() if not l.startswith("Fra:")]
    except OSError:
        return ""
    return "\n".join(lines[-n:])
