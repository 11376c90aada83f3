"""The labels' pose search (texpose.pose.search) on a finished selfsup demo or loop: the estimator's predictions
on the training photos against their truth, before and after the search, at the defaults and at settings given.

    python benchmarks/pose_search.py --run runs/selfsup_demo [--set candidates=100 --set reach_deg=30]
                                     [--objects 1] [--views 60] [--threads 2]

Reads RUN/texpose/loop1/labels (its before_search/ when the run searched: the estimator's own predictions,
and their predicted masks), the photos and their GT in RUN/data, and the CAD colours in RUN/data/models (a
loop's OUT: OUT/loop1/labels, and the dataset and scene of its run_info_selfsup.json);
prints per object the median rotation / translation error and the share within 10 deg of the predictions
(the baseline, measured here), then of the searched poses at the defaults and, with --set, at those
settings, with the seconds per view and the ratio of the median rotation error to the baseline's.
Writes nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def errors(poses: list[np.ndarray], gts: list[np.ndarray]) -> np.ndarray:
    """(N, 2) rotation (deg) and translation (mm) errors of (4, 4) poses against their GT."""
    from texpose.eval.pose_metrics import re_te

    if not poses:
        return np.zeros((0, 2))
    return np.stack(re_te(np.stack(poses), np.stack(gts)), axis=1)


def row(name: str, e: np.ndarray, base: float, secs: float | None = None) -> str:
    s = f"  {name:34s} rotation {np.median(e[:, 0]):6.2f} deg ({np.median(e[:, 0]) / base:4.2f} x)  translation " \
        f"{np.median(e[:, 1]):6.1f} mm  within 10 deg {100 * np.mean(e[:, 0] < 10):5.1f} %"
    return s + ("" if secs is None else f"  {secs:5.2f} s / view")


def parse_sets(items: list[str]):
    from texpose.pose.search import PoseSearchConfig

    base = PoseSearchConfig(enabled=True)
    types = {f.name: type(getattr(base, f.name)) for f in fields(base)}
    out = {}
    for it in items:
        k, _, v = it.partition("=")
        if k not in types:
            raise SystemExit(f"--set {it}: unknown key; keys: {', '.join(types)}")
        out[k] = tuple(float(x) for x in v.split(",")) if types[k] is tuple else types[k](v)
    return replace(base, **out)


def run_labels(run: Path):
    """(labels folder, dataset, scene) of a selfsup demo folder (RUN/texpose/loop1/labels, RUN/data scene 0) or
    of a loop's OUT on any dataset (OUT/loop1/labels; dataset, scene and split from its run_info_selfsup.json)."""
    import json

    from texpose.data.bop import BopDataset

    if (run / "loop1" / "labels").is_dir():
        cfg = json.loads((run / "run_info_selfsup.json").read_text())["config"]
        ds = BopDataset(cfg["dataset"])
        return run / "loop1" / "labels", ds, ds.scene(cfg["scene_id"], cfg.get("split", "test"))
    labels = run / "texpose" / "loop1" / "labels"
    if not labels.is_dir():
        raise SystemExit(f"{run}: no labels (loop1/labels or texpose/loop1/labels); run `texpose selfsup --out "
                         f"{run}` first")
    ds = BopDataset(run / "data")
    return labels, ds, ds.scene(0, "test")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a finished `texpose selfsup` demo folder, or a loop's OUT on a "
                    "dataset with GT (e.g. benchmarks/selfsup.py's OUT/cpu/obj_000009/texpose)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a PoseSearchConfig field")
    ap.add_argument("--objects", default=None, help="object ids, comma-separated (default: every labelled one)")
    ap.add_argument("--views", type=int, default=None, help="at most this many views per object")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)

    from texpose.data.io import read_mask
    from texpose.data.results import read_results
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.pose.search import PoseSearchConfig, search_pose
    from texpose.runinfo import set_threads

    set_threads(a.threads)
    run = Path(a.run)
    labels, ds, scene = run_labels(run)
    src = labels / "before_search" if (labels / "before_search").is_dir() else labels
    configs = {"defaults": PoseSearchConfig(enabled=True)}
    if a.set:
        configs[" ".join(a.set)] = parse_sets(a.set)
    oids = [int(x) for x in a.objects.split(",")] if a.objects else \
        sorted(int(p.name.split("_")[1]) for p in src.glob("obj_*"))
    for oid in oids:
        ests = read_results(src / f"obj_{oid:06d}" / "poses.csv")[:a.views]
        gts = [next(g for g in scene.gt[e.im_id] if g.obj_id == oid).T_m2c for e in ests]
        e0 = errors([e.T_m2c for e in ests], gts)
        base = float(np.median(e0[:, 0]))
        print(f"object {oid}: {len(ests)} training photos ({src})")
        print(row("the estimator's predictions", e0, base))
        caster = MeshRaycaster(load_mesh(ds.model_path(oid)))
        for name, cfg in configs.items():
            rng = np.random.default_rng(0)
            t = time.perf_counter()
            out = [search_pose(caster, scene.rgb(e.im_id), read_mask(src / f"obj_{oid:06d}" / "masks" /
                                                                      f"{e.im_id:06d}.png"),
                               scene.camera(e.im_id).cam_K, e.T_m2c, cfg, rng).T_m2c for e in ests]
            print(row(f"searched ({name})", errors(out, gts), base, (time.perf_counter() - t) / max(len(ests), 1)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
