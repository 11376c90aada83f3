"""Render jobs started from any folder (relative job file, model and --out paths, as a user running the demo
in their own folder), and the Blender workers' scratch folders: a killed worker's is removed by the next
run, a running worker's is kept."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from texpose.data.bop import read_scene_gt
from texpose.render.jobfiles import (SCRATCH, make_scratch, pid_alive, pid_namespace, remove_stale_scratch,
                                     scratch_root)
from texpose.render.runner import run_job
from texpose.render.spec import CameraSpec, JobSpec, ObjectSpec, RenderSettings

REPO = Path(__file__).resolve().parents[2]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert not pid_alive(p.pid)
    return p.pid


def _scratch_of(pid: int, root: Path, ns: int | None = None) -> Path:
    d = root / f"{SCRATCH}{pid}_{pid_namespace() if ns is None else ns}_test"
    d.mkdir()
    (d / "frame_000003.exr").write_bytes(b"\0" * 49_000)  # what a killed worker left in /dev/shm
    return d


def test_stale_scratch_of_dead_processes_only(tmp_path):
    pid = _dead_pid()
    dead, live = _scratch_of(pid, tmp_path), _scratch_of(os.getpid(), tmp_path)
    # another pid namespace's (a container sharing /dev/shm with the host): its pids cannot be checked here
    elsewhere = _scratch_of(pid, tmp_path, ns=pid_namespace() + 1)
    other = tmp_path / "texpose_render_abc123"  # no pid in the name: whose it is cannot be told
    other.mkdir()
    assert remove_stale_scratch(tmp_path) == [dead]
    assert not dead.exists() and live.is_dir() and elsewhere.is_dir() and other.is_dir()
    mine = make_scratch(tmp_path)
    assert mine.name.startswith(f"{SCRATCH}{os.getpid()}_{pid_namespace()}_")
    assert remove_stale_scratch(tmp_path) == [] and mine.is_dir()


@pytest.mark.blender
def test_cli_render_from_another_folder(gen_mesh_path, tmp_path):
    """`texpose render job.json --out out` in the user's folder, everything relative; a scratch folder of
    a killed worker (a dead pid) is removed by this run, one of a running process is kept."""
    work = tmp_path / "work"
    (work / "models").mkdir(parents=True)
    shutil.copy(gen_mesh_path, work / "models" / "obj.ply")
    (work / "jobs").mkdir()
    (work / "jobs" / "job.json").write_text(json.dumps({
        "objects": [{"path": "../models/obj.ply", "obj_id": 100}], "out_dir": "ignored", "num_frames": 2,
        "camera": {"width": 48, "height": 40, "cam_K": [55.0, 0.0, 23.5, 0.0, 56.0, 19.5, 0.0, 0.0, 1.0]},
        "pose": {"random": {"distance_mm": [350.0, 500.0]}}, "render": {"samples": 1, "threads": 1}}))
    root = scratch_root()
    dead, live = _scratch_of(_dead_pid(), root), _scratch_of(os.getpid(), root)
    before = set(root.glob(f"{SCRATCH}*"))
    try:
        p = subprocess.run([sys.executable, "-m", "texpose.cli", "render", "jobs/job.json", "--out", "out",
                            "--no-progress"], cwd=work, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        chunk = work / "out" / "train_pbr" / "000000"
        assert sorted(read_scene_gt(chunk / "scene_gt.json")) == [0, 1]
        assert len(list((chunk / "rgb").glob("*.png"))) == 2
        assert not dead.exists() and live.is_dir()
        # the run's worker removed its own (left: only folders of processes still running, someone else's)
        assert all(pid_alive(int(d.name[len(SCRATCH):].split("_")[0])) for d in set(root.glob(f"{SCRATCH}*")) - before)
    finally:
        shutil.rmtree(live, ignore_errors=True)
        shutil.rmtree(dead, ignore_errors=True)


@pytest.mark.blender
def test_api_job_with_relative_paths(gen_mesh_path, tmp_path, monkeypatch):
    """A job built in code with paths relative to the current folder (the bake demo's photos), run there."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(gen_mesh_path, tmp_path / "obj.ply")
    job = JobSpec(objects=[ObjectSpec(path="obj.ply", obj_id=100)], out_dir="runs/demo/photos", num_frames=1,
                  camera=CameraSpec(width=40, height=32, cam_K=[50.0, 0.0, 19.5, 0.0, 50.0, 15.5, 0.0, 0.0, 1.0]),
                  render=RenderSettings(samples=1, threads=1))
    job.pose.random.distance_mm = (350.0, 500.0)
    out = run_job(job, progress=False)
    assert (tmp_path / out / "train_pbr" / "000000" / "rgb" / "000000.png").is_file()
    assert json.loads((tmp_path / "runs/demo/photos/job.json").read_text())["base_dir"] == str(tmp_path)


@pytest.mark.blender
def test_crashed_worker_leaves_no_scratch(tiny_job, gen_mesh_path, monkeypatch):
    """A worker that dies mid-job (here: abort() at its first frame) cannot remove its scratch folder: the
    runner removes it when it sees the worker exit."""
    from texpose.render.runner import RenderError
    from texpose.render.spec import job_from_dict

    root = scratch_root()
    before = set(root.glob(f"{SCRATCH}*"))
    monkeypatch.setenv("TEXPOSE_RENDER_CRASH_AT", "0")
    job = job_from_dict(tiny_job([{"path": str(gen_mesh_path), "obj_id": 100}], num_frames=1)).validate()
    with pytest.raises(RenderError, match=r"shard 0 .* at frame 0"):
        run_job(job, progress=False)
    assert all(pid_alive(int(d.name[len(SCRATCH):].split("_")[0])) for d in set(root.glob(f"{SCRATCH}*")) - before)
