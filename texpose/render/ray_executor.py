"""Render shards as Ray tasks (``texpose render --executor ray``): the same job, the same bytes.

Each shard is one Ray task (``num_cpus`` = its Blender threads, ``num_gpus`` 1 with ``--device
cuda|optix``) that runs the Blender worker process exactly as the local executor does
(:mod:`texpose.render.runner`). Without a shared filesystem (the default) the task gets the job and its
input files (models with their textures, pose lists, HDRIs, background photos) through Ray's object
store, renders into a scratch folder of its node, and streams every finished frame back (a streaming
generator: the frame's files, then its done marker); the driver writes them atomically into the BOP
layout, marker last, so the output is byte-identical to the local executor's and a frame counts only when
complete. ``--shared-fs``: the workers write in place and stream only their progress.

Faults: a task whose worker or node dies is submitted again (``retries`` times) with the frames the driver
already has, which are not rendered again; a shard that fails every attempt stops the job with its last
Blender log lines and the frame that failed; Ctrl-C cancels the tasks. Resume after a killed driver works
as with the local executor (done markers). A local Ray instance (no ``ray_address``) binds to the loopback
interface only (node IP 127.0.0.1, no dashboard, no usage statistics) and is shut down at the end.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

from ..data.io import read_json, write_bytes, write_text
from ..runinfo import write_run_info
from .jobfiles import (PACKAGE_PARENT, RAY_SCRATCH, RenderError, last_frame, log_tail, make_scratch, prepare,
                       remove_scratch_of, remove_stale_scratch, worker_command, worker_env)
from .shards import chunk_dir
from .spec import JobSpec, job_from_dict
from .writer import done_markers

INSTALL_HINT = "the ray executor needs Ray: pip install 'texpose[ray]' (or pip install ray)"
CHUNK_JSON = ("scene_camera.json", "scene_gt.json", "scene_gt_info.json")
KILL_ENV = "TEXPOSE_RAY_KILL_AT"  # test hook "SHARD:N": the task's process dies after N frames, first attempt


def import_ray():
    try:
        import ray
    except ImportError:
        raise RenderError(INSTALL_HINT) from None
    return ray


HEAD_HINT = ("start a head node there with `ray start --head` (it listens on port 6379 unless given --port), "
             "or leave --ray-address out to render on a local Ray instance")
PROBE_TIMEOUT_S = 5.0


def check_address(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Raise :class:`RenderError` naming ``address`` unless something accepts TCP connections there.

    ray.init retries an address where nothing listens for minutes, printing only its own reconnect lines;
    a plain connect answers at once (refused) or within ``timeout`` (a host that does not answer).
    'auto' (the cluster this machine runs or RAY_ADDRESS names) is left to Ray, which fails at once."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rstrip("/").rpartition(":")
    if not sep or not port.isdigit():
        raise RenderError(f"--ray-address {address}: expected HOST:PORT of a Ray head node (e.g. 10.0.0.5:6379)"
                          f"; {HEAD_HINT}")
    host = host.strip("[]")  # [::1]:6379
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as e:
        why = "no answer" if isinstance(e, TimeoutError) else (e.strerror or type(e).__name__)
        raise RenderError(f"no Ray cluster at {address} ({why}); {HEAD_HINT}") from None


def connect(address: str | None, num_cpus: int | None = None) -> bool:
    """Join the cluster at ``address``, or start a loopback-only local instance; True if started here.
    An address where no Ray head node answers raises :class:`RenderError` within seconds."""
    if address is None:
        # Ray replaces a 127.0.0.1 node IP by the machine's address unless "clusters" are off, which is what
        # a local instance needs: every server on the loopback interface
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = import_ray()
    if ray.is_initialized():
        return False
    if address is None:  # the flag is read when ray is imported: someone may have imported it before us
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False
    kw = dict(include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    if address is None:
        ray.init(num_cpus=num_cpus, _node_ip_address="127.0.0.1", **kw)
        return True
    check_address(address)
    try:
        ray.init(address=address, **kw)
    except ConnectionError as e:
        raise RenderError(f"no Ray cluster at {address}: {e}; {HEAD_HINT}") from None
    return False


# --------------------------------------------------------------- the files a job reads
def input_files(job: JobSpec) -> list[Path]:
    """Every file the workers read: models with the files beside them of the same stem (textures,
    MTL), the listed poses and cameras, HDRIs and background photos."""
    out: list[Path] = []
    for o in job.objects:
        p = job.resolve(o.path)
        out += sorted(q for q in p.parent.glob(p.stem + "*") if q.is_file())
        if p.suffix.lower() == ".obj" and (p.parent / f"{p.stem}.mtl").is_file():
            for line in (p.parent / f"{p.stem}.mtl").read_text(errors="replace").splitlines():
                if line.strip().startswith("map_") and (p.parent / line.split()[-1]).is_file():
                    out.append(p.parent / line.split()[-1])
    for f in (job.pose.scene_gt, job.pose.scene_camera, *job.recipe.hdri):
        if f:
            out.append(job.resolve(f))
    if job.recipe.images:
        out += sorted(q for q in job.resolve(job.recipe.images).rglob("*") if q.is_file())
    return list(dict.fromkeys(p.resolve() for p in out))


def _localise(job_dict: dict, files: dict[str, bytes], root: Path) -> dict:
    """Write the shipped input files under ``root`` and point the job at them."""
    for p, data in files.items():
        q = root / "inputs" / p.lstrip("/")
        q.parent.mkdir(parents=True, exist_ok=True)
        q.write_bytes(data)
    d = dict(job_dict)
    # the same resolved paths as input_files() shipped (a job's "../models/x.ply", symlinks)
    loc = lambda p: str(root / "inputs" / str(Path(p).resolve()).lstrip("/")) if p else p  # noqa: E731
    base = Path(d["base_dir"])
    absolute = lambda p: str(p if Path(p).is_absolute() else base / p) if p else p  # noqa: E731
    d["objects"] = [{**o, "path": loc(absolute(o["path"]))} for o in d["objects"]]
    d["pose"] = {**d["pose"], "scene_gt": loc(absolute(d["pose"]["scene_gt"])),
                 "scene_camera": loc(absolute(d["pose"]["scene_camera"]))}
    rc = d["recipe"]
    d["recipe"] = {**rc, "hdri": [loc(absolute(h)) for h in rc["hdri"]], "images": loc(absolute(rc["images"]))}
    d["out_dir"] = str(root / "out")
    return d


# --------------------------------------------------------------- the task
def _frame_files(chunk: Path, im: int) -> dict[str, bytes]:
    """The files of frame ``im`` in ``chunk`` (relative path -> bytes), its marker excluded."""
    out = {}
    for sub in ("rgb", "depth", "mask", "mask_visib", "coords", "depth_exr"):
        d = chunk / sub
        if d.is_dir():
            for p in sorted(d.glob(f"{im:06d}[._]*")):
                if not p.name.startswith("."):
                    out[f"{sub}/{p.name}"] = p.read_bytes()
    return out


HOOKS = (KILL_ENV, "TEXPOSE_RENDER_CRASH_AT")  # test hooks the driver passes on (workers keep their own env)


def shard_task(job_dict: dict, shard: int, done: dict[int, bytes], files: dict[str, bytes] | None,
               attempt: int, threads: int, python: str | None = None, hooks: dict[str, str] | None = None):
    """Ray task body (a generator): render shard ``shard`` with the Blender worker; yields
    ``{"frame": im_id, "files": {...}, "marker": bytes, "node": id}`` per finished frame, then
    ``{"final": {name: bytes}, "log": text, "node": id}``. ``done``: markers of frames the driver has."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    hooks = hooks or {}
    kill = hooks.get(KILL_ENV)
    kill_after = int(kill.split(":")[1]) if kill and attempt == 0 and int(kill.split(":")[0]) == shard else None
    # the temp folder (on disk, not memory: inputs and frames); named with this task's pid so that a later
    # task removes it after a node or worker kill (remove_stale_scratch)
    tmp = Path(tempfile.gettempdir())
    remove_stale_scratch(tmp, RAY_SCRATCH)
    scratch = make_scratch(tmp, RAY_SCRATCH)
    try:
        d = job_dict if files is None else _localise(job_dict, files, scratch)
        job = job_from_dict(d)
        out = Path(job.out_path)
        chunk = chunk_dir(job, shard)
        (chunk / ".done").mkdir(parents=True, exist_ok=True)
        for im, marker in done.items():  # the worker skips them; finalize() merges their records
            (chunk / ".done" / f"{im:06d}.json").write_bytes(marker)
        job_path = scratch / "job.json"
        from .spec import save_job

        save_job(job, job_path)
        (out / "logs").mkdir(parents=True, exist_ok=True)
        log = out / "logs" / f"shard_{shard:06d}.log"
        env = worker_env(threads, {**{k: v for k, v in os.environ.items() if k not in HOOKS}, **hooks})
        env.pop(KILL_ENV, None)
        with open(log, "a") as fh:
            # inputs shipped: the chunk holds the driver's markers, not their files (the driver checked those)
            p = subprocess.Popen(worker_command(job_path, shard, threads, python, trust_markers=files is not None),
                                 stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=str(PACKAGE_PARENT))
            sent = set(done)
            try:
                yield from _stream(p, chunk, sent, files is not None, node, kill_after)
            finally:  # cancelled (Ctrl-C at the driver) or failed: no Blender left behind
                if p.poll() is None:
                    p.kill()
                    p.wait()
                remove_scratch_of(p.pid)  # the Blender worker's, should it have died without removing it
        if p.returncode != 0:
            raise RenderError(f"render shard {shard} failed with exit code {p.returncode} on node {node[:12]} "
                              f"at {last_frame(log)}\n--- last lines ---\n{log_tail(log)}")
        final = {name: (chunk / name).read_bytes() for name in CHUNK_JSON if (chunk / name).is_file()}
        yield {"final": final, "log": log.read_text(errors="replace"), "node": node}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _stream(p: subprocess.Popen, chunk: Path, sent: set, ship: bool, node: str, kill_after: int | None):
    """Yield each frame the worker marks done, until the worker exits."""
    n = 0
    while True:
        finished = p.poll() is not None
        for m in done_markers(chunk / ".done"):  # not a marker's temporary file, being written
            im = int(m.stem)
            if im in sent:
                continue
            sent.add(im)
            n += 1
            yield {"frame": im, "files": _frame_files(chunk, im) if ship else {}, "marker": m.read_bytes(),
                   "node": node}
            if kill_after is not None and n >= kill_after:  # test hook: a node dies mid-shard
                p.kill()
                time.sleep(2.0)  # the frame reaches the driver first
                os._exit(1)
        if finished:
            return
        time.sleep(0.2)


# --------------------------------------------------------------- the driver
def _done_markers(chunk: Path) -> dict[int, bytes]:
    d = chunk / ".done"
    return {int(p.stem): p.read_bytes() for p in done_markers(d)}


def _write_frame(chunk: Path, item: dict) -> None:
    for rel, data in item["files"].items():
        write_bytes(chunk / rel, data)
    write_bytes(chunk / ".done" / f"{item['frame']:06d}.json", item["marker"])  # last: the frame is complete


def run_job_ray(job: JobSpec, address: str | None = None, shared_fs: bool = False, threads: int | None = None,
                progress: bool = True, retries: int = 2, python: str | None = None) -> Path:
    """Render ``job`` on Ray (see the module's doc); returns the output folder."""
    from tqdm import tqdm

    ray = import_ray()
    if address is not None:  # before the set-up: a wrong address fails at once
        check_address(address)
    prep = prepare(job, threads=threads)
    out = Path(job.out_path)
    num_frames, threads = prep.num_frames, prep.threads
    started = connect(address, num_cpus=None if address else len(os.sched_getaffinity(0)))
    job_dict = read_json(prep.job_path)
    files_ref = None if shared_fs else ray.put({str(p): p.read_bytes() for p in input_files(job)})
    gpus = 1 if job.render.device in ("cuda", "optix") else 0
    hooks = {k: os.environ[k] for k in HOOKS if k in os.environ}
    remote = ray.remote(shard_task).options(num_cpus=threads, num_gpus=gpus, max_retries=0,
                                            num_returns="streaming")
    shards = prep.shards
    attempts = {k: 0 for k in shards}
    nodes: Counter = Counter()

    def submit(k: int):
        return remote.remote(job_dict, k, _done_markers(chunk_dir(job, k)), files_ref, attempts[k], threads, python,
                             hooks)

    gens = {submit(k): k for k in shards}
    bar = tqdm(total=num_frames, desc="render (ray)", unit="img", disable=not progress, smoothing=0.1)
    bar.update(sum(len(_done_markers(chunk_dir(job, k))) for k in shards))
    try:
        while gens:
            ready, _ = ray.wait(list(gens), num_returns=1, timeout=1.0)
            for g in ready:
                k = gens[g]
                try:
                    item = ray.get(next(g))
                except StopIteration:
                    del gens[g]
                    continue
                except (ray.exceptions.RayTaskError, ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.ObjectLostError, ray.exceptions.TaskUnschedulableError) as e:
                    del gens[g]
                    attempts[k] += 1
                    cause = e.as_instanceof_cause() if isinstance(e, ray.exceptions.RayTaskError) else e
                    if attempts[k] > retries:
                        what = str(cause) if isinstance(cause, RenderError) else f"{type(cause).__name__}: {cause}"
                        raise RenderError(f"render shard {k} (chunk {chunk_dir(job, k)}) failed on all "
                                          f"{attempts[k]} attempts; the last: {what}") from None
                    gens[submit(k)] = k  # again, without the frames already here
                    continue
                chunk = chunk_dir(job, k)
                if "final" in item:
                    for name, data in item["final"].items():
                        write_bytes(chunk / name, data)
                    write_text(out / "logs" / f"shard_{k:06d}.log", item["log"])
                    continue
                if not shared_fs:
                    _write_frame(chunk, item)
                nodes[item["node"][:12]] += 1
                bar.update(1)
    except (KeyboardInterrupt, RenderError) as e:  # cancel the other tasks (they stop their Blender)
        for g in gens:
            ray.cancel(g)
        if isinstance(e, KeyboardInterrupt):  # keep only complete frames, as the local executor does
            from .writer import ChunkWriter

            for k in shards:
                if chunk_dir(job, k).is_dir():
                    ChunkWriter(chunk_dir(job, k), job.render).finalize()
        raise
    finally:
        bar.close()
        if started:
            ray.shutdown()
    write_run_info(out, "render", job, job.seed, extra={"executor": "ray", "address": address or "local",
                                                        "shared_fs": shared_fs, "frames_per_node": dict(nodes),
                                                        "attempts": {str(k): v + 1 for k, v in attempts.items()}})
    return out
