"""Render a job into a BOP dataset: :func:`render_job`, what ``texpose render`` runs and ``texpose.render_job``
is (the Python API, :mod:`texpose.api`)."""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from .spec import JobSpec, load_job


def render_job(job: JobSpec | str | os.PathLike, out: str | os.PathLike | None = None, *,
               threads: int | None = None, progress: bool = True, executor: str = "local",
               ray_address: str | None = None, shared_fs: bool = False, contact_sheet: bool = False) -> Path:
    """Render ``job`` with Blender (Cycles) into a BOP dataset; returns its folder (absolute).

    ``job``: a :class:`~texpose.render.spec.JobSpec`, or the path of a job file (JSON or YAML; the paths in
    it are relative to the file, as ``texpose render JOB`` reads it). A JobSpec's relative paths are relative
    to its ``base_dir``, and a relative ``base_dir`` (the default ``"."``) to the current folder; the JobSpec
    given is not changed. ``out``: the output folder instead of the job's ``out_dir`` (relative: to the
    current folder).

    ``threads``: Blender threads per shard (default: the cores over the workers); ``progress``: a progress
    bar; ``executor``: ``local`` (shards as processes here) or ``ray`` (Ray tasks, ``ray_address`` a running
    cluster, ``shared_fs`` the workers write in place), the same images; ``contact_sheet``: also write
    OUT/contact_sheet.png.

    The output (units: mm, OpenCV camera, poses T_m2c): OUT/camera.json, OUT/SPLIT/SSSSSS/{rgb/IIIIII.png
    (H x W x 3 uint8), depth/ (uint16, ``render.depth_scale`` mm per unit), mask/, mask_visib/ (IIIIII_KKKKKK.png),
    coords/ EXR, scene_camera.json, scene_gt.json, scene_gt_info.json}. A rerun resumes: finished frames are
    kept. Raises :class:`~texpose.render.spec.JobError` for an invalid job, before any rendering, and
    :class:`~texpose.render.runner.RenderError` when a shard fails.
    """
    from .runner import run_job

    if isinstance(job, JobSpec):
        job = replace(job, base_dir=str(Path(job.base_dir).expanduser().absolute()))
    else:
        job = load_job(job)  # its errors name the file
    if out is not None:
        job = replace(job, out_dir=str(Path(out).expanduser().absolute()))
    job.validate()
    path = Path(run_job(job, threads=threads, progress=progress, executor=executor, ray_address=ray_address,
                        shared_fs=shared_fs)).absolute()
    if contact_sheet:
        from .contact_sheet import contact_sheet as write_sheet

        write_sheet(path, path / "contact_sheet.png")
    return path
