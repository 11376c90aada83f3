"""``texpose selfsup --executor ray``: one Ray task per object, each the loop of that object alone in
OUT/obj_NNNNNN/ (what ``texpose selfsup --obj-ids K --out OUT/obj_NNNNNN`` writes, run after run). The
tasks read the dataset and write OUT at the same paths on every node (a shared filesystem, or one machine);
a local Ray instance binds to 127.0.0.1 only (texpose.render.ray_executor.connect)."""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from ..data.io import write_json
from .config import SelfSupConfig


def per_object_configs(cfg: SelfSupConfig) -> dict[int, SelfSupConfig]:
    """The loop of each object alone, in OUT/obj_NNNNNN/."""
    return {int(o): replace(cfg, obj_ids=[int(o)], out=str(Path(cfg.out) / f"obj_{int(o):06d}")) for o in cfg.obj_ids}


def _loop(cfg: SelfSupConfig) -> dict:
    from .loop import run_selfsup

    return run_selfsup(cfg)


def run_per_object_ray(cfg: SelfSupConfig, address: str | None = None) -> dict[int, dict]:
    """Run every object's loop as a Ray task (``cfg.threads`` CPUs each, a GPU with ``device: cuda``);
    returns each object's summary (what run_selfsup returns) and writes OUT/objects.json."""
    from ..render.ray_executor import connect, import_ray

    ray = import_ray()
    started = connect(address, num_cpus=None if address else len(os.sched_getaffinity(0)))
    try:
        task = ray.remote(_loop).options(num_cpus=max(1, int(cfg.threads or 1)),
                                         num_gpus=1 if str(cfg.device).startswith("cuda") else 0, max_retries=1)
        refs = {oid: task.remote(c) for oid, c in per_object_configs(cfg).items()}
        out = {oid: ray.get(r) for oid, r in refs.items()}
    finally:
        if started:
            ray.shutdown()
    write_json(Path(cfg.out) / "objects.json", {"executor": "ray", "address": address or "local",
                                                "objects": {str(o): str(Path(cfg.out) / f"obj_{o:06d}") for o in out}})
    return out
