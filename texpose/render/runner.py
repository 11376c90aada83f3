"""Run a render job: one subprocess per shard (``texpose.render.blender.worker``),
``workers`` of them at a time, with a progress bar (images/s, ETA) read from
the done markers. A failed shard raises :class:`RenderError` naming the shard,
the frame it was rendering and its log file. Re-running a killed job resumes:
done frames are skipped. No bpy in this process.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from .jobfiles import RenderError, _count_done, _last_frame, _tail, prepare  # noqa: F401  (RenderError: API)
from .shards import chunk_dir, shard_frames
from .spec import JobSpec

EXECUTORS = ("local", "ray")


def run_job(job: JobSpec, workers: int | None = None, threads: int | None = None,
            progress: bool = True, python: str | None = None, num_frames: int | None = None,
            executor: str = "local", ray_address: str | None = None, shared_fs: bool = False) -> Path:
    """Render all shards of ``job``; returns the output folder.

    workers: shards rendered at once (default job.workers); threads: Blender
    threads per shard (default: cores / workers). num_frames: total frames (for
    the progress bar; computed by the planner when None). executor ``ray``: the shards
    as Ray tasks (:mod:`texpose.render.ray_executor`; ``ray_address`` a running cluster,
    ``shared_fs`` workers write in place), the same output.
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise RenderError(f"executor {executor!r} not in {EXECUTORS}")
    if executor == "ray":
        from .ray_executor import run_job_ray

        return run_job_ray(job, ray_address, shared_fs, threads, progress, python=python)

    job_path = prepare(job)
    out = Path(job.out_path)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    workers = max(1, min(workers or job.workers, job.shards))
    cores = len(os.sched_getaffinity(0))
    threads = threads or job.render.threads or max(1, cores // workers)
    from .meshcache import load_mesh_cached
    from .plan import count_frames, mesh_cache_dir

    if num_frames is None:
        num_frames = count_frames(job)
    for o in job.objects:  # parse each model once here; the shards read the cache
        load_mesh_cached(job.resolve(o.path), o.units, mesh_cache_dir(job))
    pending = [k for k in range(job.shards) if shard_frames(num_frames, job.shards, k)]
    running: dict[int, tuple[subprocess.Popen, Path, object]] = {}
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), PYTHONUNBUFFERED="1")
    failures = []
    bar = tqdm(total=num_frames, desc="render", unit="img", disable=not progress, smoothing=0.1)
    bar.update(_count_done(job))
    try:
        while pending or running:
            while pending and len(running) < workers:
                k = pending.pop(0)
                log = logs / f"shard_{k:06d}.log"
                fh = open(log, "a")
                p = subprocess.Popen([python or sys.executable, "-m", "texpose.render.blender.worker",
                                      str(job_path), str(k), "--threads", str(threads)],
                                     stdout=fh, stderr=subprocess.STDOUT, env=env,
                                     cwd=str(Path(__file__).resolve().parents[2]))
                running[k] = (p, log, fh)
            time.sleep(0.3)
            for k in list(running):
                p, log, fh = running[k]
                if p.poll() is not None:
                    fh.close()
                    del running[k]
                    if p.returncode != 0:
                        failures.append((k, p.returncode, log))
            done = _count_done(job)
            bar.update(done - bar.n)
            if failures:
                break
    finally:
        for k, (p, log, fh) in running.items():
            if failures:
                p.terminate()
                p.wait()
            fh.close()
        bar.close()
    if failures:
        k, rc, log = failures[0]
        raise RenderError(f"render shard {k} (chunk {chunk_dir(job, k)}) failed with exit code {rc} at "
                          f"{_last_frame(log)}; see the log {log}\n--- last lines ---\n{_tail(log)}")
    return out
