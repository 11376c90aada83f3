"""Run a render job: one subprocess per shard (``texpose.render.blender.worker``),
``workers`` of them at a time, with a progress bar (images/s, ETA) read from
the done markers. A failed shard raises :class:`RenderError` naming the shard,
the frame it was rendering and its log file. Re-running a killed job resumes:
done frames are skipped. No bpy in this process.
"""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

from .jobfiles import (PACKAGE_PARENT, RenderError, count_done, last_frame, log_tail,  # noqa: F401
                       prepare, remove_scratch_of, worker_command, worker_env)  # RenderError: API
from .shards import chunk_dir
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

    prep = prepare(job, workers, threads, num_frames)
    out = Path(job.out_path)
    logs = out / "logs"
    pending = list(prep.shards)
    running: dict[int, tuple[subprocess.Popen, Path, object]] = {}
    env = worker_env(prep.threads)
    failures = []
    bar = tqdm(total=prep.num_frames, desc="render", unit="img", disable=not progress, smoothing=0.1)
    bar.update(count_done(job))
    try:
        while pending or running:
            while pending and len(running) < prep.workers:
                k = pending.pop(0)
                log = logs / f"shard_{k:06d}.log"
                fh = open(log, "a")
                p = subprocess.Popen(worker_command(prep.job_path, k, prep.threads, python),
                                     stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=str(PACKAGE_PARENT))
                running[k] = (p, log, fh)
            time.sleep(0.3)
            for k in list(running):
                p, log, fh = running[k]
                if p.poll() is not None:
                    fh.close()
                    del running[k]
                    remove_scratch_of(p.pid)  # a crashed or killed worker could not remove its own
                    if p.returncode != 0:
                        failures.append((k, p.returncode, log))
            done = count_done(job)
            bar.update(done - bar.n)
            if failures:
                break
    finally:
        for k, (p, log, fh) in running.items():
            if failures:
                p.terminate()
                p.wait()
                remove_scratch_of(p.pid)
            fh.close()
        bar.close()
    if failures:
        k, rc, log = failures[0]
        raise RenderError(f"render shard {k} (chunk {chunk_dir(job, k)}) failed with exit code {rc} at "
                          f"{last_frame(log)}; see the log {log}\n--- last lines ---\n{log_tail(log)}")
    return out
