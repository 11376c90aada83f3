"""Render shards as Ray tasks on a local, loopback-only Ray instance with 2 CPUs: the same bytes as the
local executor, a task killed mid-shard retried without rendering its frames again, a shard that always
fails stops the job with its log, and without Ray the install hint."""
from __future__ import annotations

import builtins
import importlib.util
import os
from pathlib import Path

import pytest

from texpose.render import ray_executor
from texpose.render.runner import RenderError, run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender
if importlib.util.find_spec("ray") is None:
    pytest.skip("Ray is installed by make test (pip install -e '.[dev,ray]')", allow_module_level=True)


def _files(root: Path) -> dict[str, bytes]:
    """Every output file of the BOP split (done markers carry timings and are left out)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted((root / "train_pbr").rglob("*"))
            if p.is_file() and ".done" not in p.parts}


@pytest.fixture(scope="module")
def local_ray():
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # 127.0.0.1 stays the node IP
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    assert ray_executor.connect(None, num_cpus=2)
    import ray

    node = ray.nodes()[0]
    assert node["NodeManagerAddress"] == "127.0.0.1"
    yield
    ray.shutdown()


def _job(tiny_job, lmo_root, name, frames=6, shards=3, **kw):
    objs = [{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}]
    return job_from_dict(tiny_job(objs, num_frames=frames, shards=shards, workers=2, name=name,
                                  crop={"enabled": True, "size": 40}, recipe={"name": "hdri"},
                                  render={"samples": 1, "threads": 1}, **kw)).validate()


def test_ray_matches_local_and_survives_a_killed_task(tiny_job, lmo_root, local_ray, monkeypatch):
    local = run_job(_job(tiny_job, lmo_root, "local"), progress=False)
    want = _files(local)
    assert len([k for k in want if k.endswith(".png") and "/rgb/" in k]) == 6
    # the same job on Ray (inputs and frames through the object store): byte-identical
    out = run_job(_job(tiny_job, lmo_root, "ray"), progress=False, executor="ray")
    assert _files(out) == want
    info = __import__("json").loads((out / "run_info_render.json").read_text())
    assert info["executor"] == "ray" and sum(info["frames_per_node"].values()) == 6
    # shard 1's task dies after its first frame: retried with that frame kept, still identical
    monkeypatch.setenv(ray_executor.KILL_ENV, "1:1")
    out = run_job(_job(tiny_job, lmo_root, "ray_killed"), progress=False, executor="ray")
    assert _files(out) == want
    info = __import__("json").loads((out / "run_info_render.json").read_text())
    assert info["attempts"] == {"0": 1, "1": 2, "2": 1}
    assert info["frames_per_node"] and sum(info["frames_per_node"].values()) == 6  # frame 2 not rendered twice


def test_ray_shard_that_always_fails_stops_with_its_log(tiny_job, lmo_root, local_ray, monkeypatch):
    monkeypatch.setenv("TEXPOSE_RENDER_CRASH_AT", "1")  # the Blender worker aborts at frame 1, every attempt
    with pytest.raises(RenderError, match=r"(?s)render shard 0 .* failed on all 3 attempts.*frame 1 \(image id 1\)"
                                          r".*last lines"):
        run_job(_job(tiny_job, lmo_root, "fails", frames=2, shards=1), progress=False, executor="ray")


def test_without_ray_the_install_hint(monkeypatch):
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(RenderError, match=r"pip install 'texpose\[ray\]'"):
        ray_executor.import_ray()


def test_ray_resumes_a_killed_run_and_writes_in_place_with_shared_fs(tiny_job, lmo_root, local_ray, monkeypatch):
    """Frames left by a run that died (here: the local executor, Blender aborting at frame 3) are kept and
    not rendered again; --shared-fs: the tasks write in place; both end as the uninterrupted job."""
    want = _files(run_job(_job(tiny_job, lmo_root, "full"), progress=False))
    monkeypatch.setenv("TEXPOSE_RENDER_CRASH_AT", "3")
    job = _job(tiny_job, lmo_root, "resumed")
    with pytest.raises(RenderError):
        run_job(job, progress=False)
    monkeypatch.delenv("TEXPOSE_RENDER_CRASH_AT")
    done_before = len(list((job.out_path / "train_pbr").glob("*/.done/*.json")))
    assert 0 < done_before < 6
    out = run_job(job, progress=False, executor="ray")
    assert _files(out) == want
    info = __import__("json").loads((out / "run_info_render.json").read_text())
    assert sum(info["frames_per_node"].values()) == 6 - done_before
    out = run_job(_job(tiny_job, lmo_root, "shared"), progress=False, executor="ray", shared_fs=True)
    assert _files(out) == want

