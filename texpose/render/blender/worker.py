"""One shard of a render job, in its own process (a Blender crash or memory
growth cannot take the job down):

    python -m texpose.render.blender.worker JOB.json SHARD [--threads N]

Renders the shard's frames that are not done yet into ``OUT/SPLIT/{SHARD:06d}``
and merges the chunk's BOP JSON files at the end. Prints ``BEGIN frame F im I``
before and ``DONE frame F ...`` after each frame (the parent reads these from
the log to name the frame of a crash).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np


def max_instances(planner) -> dict[int, int]:
    """Objects of each model a frame may need (for the scene's object pool)."""
    job = planner.job
    if job.pose.kind == "random":
        return {i: job.pose.random.objects_per_frame for i in range(len(job.objects))}
    if job.pose.kind == "physics":  # each object at most once a scene; every shard builds the same pool
        return {i: 1 for i in range(len(job.objects))}
    out: dict[int, int] = {}
    for im in planner.source_ids:
        c = Counter(planner.index_of[g.obj_id] for g in planner.source_gt[im] if g.obj_id in planner.index_of)
        for i, n in c.items():
            out[i] = max(out.get(i, 0), n)
    return out


def run_shard(job_path: str | Path, shard: int, threads: int | None = None, trust_markers: bool = False) -> int:
    """Render one shard; returns the number of frames rendered now. A frame is done when its marker exists
    and its files are as the marker records them (``trust_markers``: the marker alone)."""
    from ..jobfiles import RAY_SCRATCH, make_scratch, remove_stale_scratch
    from ..meshcache import mesh_cache_dir
    from ..plan import Planner
    from ..shards import chunk_dir, shard_frames
    from ..spec import load_job
    from ..writer import ChunkWriter

    t_start = time.perf_counter()
    # the scratch folders of killed workers (a SIGKILL leaves them in /dev/shm) and of killed Ray tasks
    remove_stale_scratch()
    remove_stale_scratch(Path(tempfile.gettempdir()), RAY_SCRATCH)
    job = load_job(job_path)
    settle = None
    if job.pose.kind == "physics":
        from .physics import settle
    planner = Planner(job, mesh_cache=mesh_cache_dir(job), settle=settle)
    if planner.skipped_obj_ids:
        print(f"note: no model for obj_ids {planner.skipped_obj_ids}: their instances are not rendered", flush=True)
    frames = shard_frames(planner.num_frames, job.shards, shard)
    writer = ChunkWriter(chunk_dir(job, shard), job.render, check_files=not trust_markers)
    todo = []
    for f in frames:
        plan = planner.frame(f)
        if not writer.is_done(plan.im_id):
            todo.append(plan)
    print(f"shard {shard}: {len(frames)} frames, {len(frames) - len(todo)} already done", flush=True)
    timing = {"shard": shard, "frames": [], "setup_s": 0.0}
    if todo:
        scratch = make_scratch()  # named with this pid: removed by a later worker should this one be killed
        try:
            _render(job, planner, writer, todo, threads, scratch, timing, t_start)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    n = writer.finalize()
    timing["total_s"] = time.perf_counter() - t_start
    from ...data.io import write_json

    write_json(Path(job.out_path) / "logs" / f"shard_{shard:06d}.timing.json", timing)
    print(f"shard {shard}: finished, {n} frames complete in the chunk", flush=True)
    return len(todo)


def _render(job, planner, writer, todo, threads, scratch: Path, timing: dict, t_start: float) -> None:
    """Render the frames ``todo`` (plans) in one Blender scene and write them."""
    from ...geometry.raycast import MeshRaycaster
    from ..labels import compute_labels
    from .scene import BlenderScene

    scene = BlenderScene(job, planner.meshes, max_instances(planner), threads=threads, tmp_dir=str(scratch))
    casters = {i: MeshRaycaster(m) for i, m in planner.meshes.items()}
    timing["setup_s"] = time.perf_counter() - t_start
    separate = job.render.label_render == "separate"
    crash_at = os.environ.get("TEXPOSE_RENDER_CRASH_AT")  # test hook: simulate a Blender crash
    for plan in todo:
        print(f"BEGIN frame {plan.frame} im {plan.im_id}", flush=True)
        if crash_at is not None and int(crash_at) == plan.frame:
            os.abort()
        t0 = time.perf_counter()
        passes, t_render = scene.render(plan)
        if separate:  # the BlenderProc way: a second, label-only render
            label_passes, t2 = scene.render_labels(plan)
            passes.index, passes.depth_mm, passes.normal_w = (label_passes.index, label_passes.depth_mm,
                                                              label_passes.normal_w)
            t_render += t2
        t1 = time.perf_counter()
        lab = compute_labels(passes, plan, planner.meshes, casters, job.render.supersample)
        t2_ = time.perf_counter()
        writer.write_frame(plan, lab, render_s=t_render)
        t3 = time.perf_counter()
        rec = {"frame": plan.frame, "total_s": t3 - t0, "render_s": t_render, "blender_io_s": t1 - t0 - t_render,
               "labels_s": t2_ - t1, "write_s": t3 - t2_}
        timing["frames"].append(rec)
        print("DONE " + json.dumps(rec), flush=True)
    scene.close()


def die_with_parent() -> None:
    """Killed with the process that started this worker (a runner killed by a signal, a cancelled Ray task)
    instead of rendering on as an orphan. Linux: prctl(PR_SET_PDEATHSIG, SIGKILL); elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        parent = os.getppid()
        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))
        if os.getppid() != parent:  # it died before the prctl: nobody waits for this shard
            sys.exit(1)


def main(argv: list[str] | None = None) -> int:
    die_with_parent()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("job")
    ap.add_argument("shard", type=int)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--trust-markers", action="store_true", help="a done marker alone marks its frame done")
    a = ap.parse_args(argv)
    try:
        run_shard(a.job, a.shard, a.threads, a.trust_markers)
    except Exception as e:  # the parent reports it with the log path
        traceback.print_exc()
        print(f"FAILED shard {a.shard}: {type(e).__name__}: {e}", flush=True)
        return 3
    return 0


if __name__ == "__main__":
    np.seterr(invalid="ignore")
    sys.exit(main())
