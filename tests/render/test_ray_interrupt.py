"""Ctrl-C at a `texpose render --executor ray` driver (its own local Ray instance, started after
test_ray.py's instance is shut down)."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from texpose.render.runner import run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender
if importlib.util.find_spec("ray") is None:
    pytest.skip("Ray is installed by make test (pip install -e '.[dev,ray]')", allow_module_level=True)


def test_ctrl_c_cancels_the_tasks_and_leaves_only_complete_frames(tiny_job, lmo_root, tmp_path):
    """SIGINT to a `texpose render --executor ray` driver (its own local instance): the tasks stop their
    Blender workers, every frame file left has its done marker, and a rerun completes the job."""
    import json
    import signal
    import subprocess
    import sys
    import time

    # long enough (200 frames) that the signal arrives while it renders: with 60, under the suite's load in CI, the
    # driver wrote its first done marker only after the workers had rendered every frame (exit 0, all 60 done)
    d = tiny_job([{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}], num_frames=200, shards=4,
                 workers=2, name="interrupted", crop={"enabled": True, "size": 64}, recipe={"name": "hdri"},
                 render={"samples": 4, "threads": 1})
    job_file = tmp_path / "job.json"
    job_file.write_text(json.dumps(d))
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # nothing of another instance
    env.update(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0")
    # SIGINT back to its default in the driver: a test run started in the background (a shell's `make test &`)
    # ignores SIGINT, children inherit that, and Python then installs no KeyboardInterrupt handler (the driver
    # finished every frame with exit 0 in such runs, sessions 29 and 31)
    p = subprocess.Popen([sys.executable, "-m", "texpose.cli", "render", str(job_file), "--executor", "ray",
                          "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    out = Path(d["out_dir"])
    t0 = time.time()
    while not list(out.glob("train_pbr/*/.done/*.json")) and time.time() - t0 < 240 and p.poll() is None:
        time.sleep(0.1)
    ended_by_itself = p.poll() is not None
    # Ctrl-C, pressed again every 3 s until the driver stops (its clean-up takes under a second)
    t1 = time.time()
    while p.poll() is None and time.time() - t1 < 60:
        p.send_signal(signal.SIGINT)
        time.sleep(3.0)
    log = p.communicate(timeout=120)[0].decode(errors="replace")[-3000:]
    n_done = len(list(out.glob("train_pbr/*/.done/*.json")))
    # the driver's own output names what happened if it did not stop on the signal (a CI run once saw exit 0)
    assert not ended_by_itself and p.returncode != 0, (ended_by_itself, p.returncode, n_done, log)
    for chunk in (out / "train_pbr").iterdir():
        done = {m.stem for m in (chunk / ".done").glob("*.json")}
        for sub in ("rgb", "depth", "mask", "mask_visib", "coords"):
            for f in (chunk / sub).glob("*") if (chunk / sub).is_dir() else []:
                assert f.name.split(".")[0].split("_")[0] in done, f
    time.sleep(2)
    # a task's worker reads its job from the task's scratch folder (texpose_ray_pid<pid>_...)
    left = subprocess.run(["pgrep", "-f", "blender.worker .*texpose_ray_pid"], capture_output=True,
                          text=True).stdout.split()
    assert not left, "Blender workers left running"
    assert len(list(out.glob("train_pbr/*/.done/*.json"))) < 200
    run_job(job_from_dict(d).validate(), progress=False)  # resumes to the whole job
    assert len(list(out.glob("train_pbr/*/rgb/*.png"))) == 200
