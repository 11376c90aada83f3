"""Ray executor benchmark: the same 24-frame labelled render job with the local executor and as Ray tasks
(inputs and frames through Ray's object store), frames/s of each and Ray's overhead; then a simulated
2-node cluster (ray.cluster_utils.Cluster: two raylets with 1 CPU each on 127.0.0.1) and the frames each
node rendered. All on the loopback interface.

    python benchmarks/render_ray.py [--frames 24] [--shards 4] [--crop 128] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback node IPs (before ray is imported)
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from texpose.render.runner import run_job  # noqa: E402
from texpose.render.spec import job_from_dict  # noqa: E402

LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def job(out: Path, name: str, a) -> dict:
    return {"objects": [{"path": str(LMO / "models" / "obj_000009.ply"), "obj_id": 9}], "out_dir": str(out / name),
            "num_frames": a.frames, "seed": 1, "shards": a.shards, "workers": 2,
            "crop": {"enabled": True, "size": a.crop}, "pose": {"random": {"distance_mm": [400.0, 1000.0]}},
            "recipe": {"name": "hdri"}, "render": {"samples": 8, "threads": 1}}


def files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted((root / "train_pbr").rglob("*"))
            if p.is_file() and ".done" not in p.parts}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--shards", type=int, default=4)
    ap.add_argument("--crop", type=int, default=128)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="texpose_bench_ray_"))
    import ray

    from texpose.render.ray_executor import connect

    rows = {}
    t0 = time.perf_counter()
    run_job(job_from_dict(job(out, "local", a)).validate(), progress=False)
    rows["local"] = time.perf_counter() - t0
    connect(None, num_cpus=2)  # started once, outside the timing (about 10 s here)
    t0 = time.perf_counter()
    run_job(job_from_dict(job(out, "ray", a)).validate(), progress=False, executor="ray")
    rows["ray"] = time.perf_counter() - t0
    ray.shutdown()
    same = files(out / "local") == files(out / "ray")
    print(f"{a.frames} frames of {a.crop} px, {a.shards} shards, 2 at a time:")
    for k, s in rows.items():
        print(f"  {k:6s} {s:6.1f} s  {a.frames / s:5.2f} frames/s")
    print(f"  Ray's overhead: {100 * (rows['ray'] / rows['local'] - 1):+.1f} %  (outputs byte-identical: {same})")

    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    t0 = time.perf_counter()
    res = run_job(job_from_dict(job(out, "two_nodes", a)).validate(), progress=False, executor="ray",
                  ray_address=cluster.address)
    wall = time.perf_counter() - t0
    ray.shutdown()
    cluster.shutdown()
    info = json.loads((res / "run_info_render.json").read_text())
    per_node = info["frames_per_node"]
    print(f"simulated 2 nodes (1 CPU each, 127.0.0.1): {wall:.1f} s, frames per node {sorted(per_node.values())} "
          f"(one shard = {a.frames // a.shards} frames); byte-identical: {files(res) == files(out / 'local')}")
    (out / "render_ray.json").write_text(json.dumps({"seconds": rows, "identical": same, "two_nodes_s": wall,
                                                     "frames_per_node": per_node}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
