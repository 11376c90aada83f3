"""One pose model for a whole dataset, trained on renders only, on every real image (issue 24).

    python benchmarks/pose_dataset.py [--obj-ids 1,5,6,8,9,10,11,12] [--preset cpu|gpu] [--iterations N]
                                      [--per-object] [--threads 2] [--set model.input_size=128 ...] [--out DIR]

``--preset gpu``: the GPU recipe (256 px, the pretrained encoder) cut to about 10 minutes on one GPU
(GPU_CHECK: 2000 crops per object, 6000 iterations); without CUDA it stops at once and says so.

(1) `texpose train-pose`'s recipe (texpose.pose.config.pose_recipe, the command's defaults) with
    every object in one model; ``--per-object``: one model per object, each with iterations /
    n_objects (the same total compute). Cached in OUT/<label>/ (a rerun resumes or reuses it).
(2) Predictions on every image of ../shared/data/lmo scene 2 from the GT amodal boxes jittered with
    seed 0 (the boxes of every other benchmark), the model's default pose (hybrid with the head).
(3) texpose.eval per object: ADD(-S), proj-2D, 5cm5deg, median rotation error, median depth error
    |z_pred / z_gt - 1|, on all images and on the test halves of benchmarks/selfsup.py (odd
    positions of the images that show the object: comparable with its (a) column); and the same
    model on 100 held-out ray-cast crops per object (sim-to-sim: what it learned, without the gap).

Prints markdown tables with the targets of issue 24 (mean ADD(-S) >= 25 %, every object > 5 %,
median depth error <= 2.5 %) and the training's wall time, iterations and crops/s; writes
OUT/<label>/summary.json. No real image or label is read by training.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox*", 11: "glue*", 12: "holepuncher"}
# --preset gpu: a check of the GPU path that fits in ~10 minutes on one GPU (estimated, not yet run: no GPU
# was lent), not the full recipe (--set num_synth=4000 --iterations 30000)
GPU_CHECK = {"num_synth": 2000, "iterations": 6000}
COLS = (("add_s_recall", "ADD(-S)", 100, ".1f"), ("proj2d_recall", "proj-2D", 100, ".1f"),
        ("cm5deg5_recall", "5cm5deg", 100, ".1f"), ("median_re_deg", "median rot. error, deg", 1, ".1f"),
        ("median_depth_error", "median depth error, %", 100, ".1f"))


def train_config(args, obj_ids: list[int]):
    from texpose.config import from_dict, merge, parse_overrides
    from texpose.pose.config import PoseTrainConfig, pose_recipe
    from texpose.runinfo import to_jsonable

    cfg = pose_recipe(args.preset)
    base = merge(to_jsonable(cfg), GPU_CHECK if args.preset == "gpu" else {})
    base = merge(base, parse_overrides(args.set))
    cfg = from_dict(PoseTrainConfig, base, where="--set")
    if args.iterations is not None:
        cfg = replace(cfg, iterations=args.iterations)
    return replace(cfg, obj_ids=obj_ids, model=replace(cfg.model, num_objects=len(obj_ids)), seed=args.seed,
                   threads=args.threads, device=args.device or cfg.device)


def train_stats(run: Path) -> dict:
    hist = json.loads((run / "history.json").read_text())
    return {"iterations": int(hist[-1]["iteration"]), "train_s": float(hist[-1]["elapsed_s"]),
            "crops_per_s": float(np.median([h["crops_per_s"] for h in hist]))}


def test_halves(ds, obj_ids: list[int]) -> dict[int, list[int]]:
    """Per object the test images of benchmarks/selfsup.py (odd positions of those that show it)."""
    from selfsup import split_images

    return {oid: split_images(ds, 2, oid)[1] for oid in obj_ids}


def evaluate_run(ds, results: Path, obj_ids: list[int]) -> dict:
    from texpose.data.results import read_results
    from texpose.eval.evaluate import EvalConfig, evaluate

    ests = read_results(results)
    out = {"all": evaluate(ds, ests, EvalConfig(scene_ids=[2], obj_ids=obj_ids)).to_json()["per_object"]}
    halves = {}
    for oid, ims in test_halves(ds, obj_ids).items():
        rep = evaluate(ds, [e for e in ests if e.obj_id == oid], EvalConfig(scene_ids=[2], obj_ids=[oid], im_ids=ims))
        halves[str(oid)] = rep.per_object[oid]
    out["test_half"] = halves
    return out


def sim_heldout(ck_path: Path, ds, obj_ids: list[int], n: int = 100) -> dict:
    """Per object, the model on ``n`` held-out ray-cast crops (seed 10000: none of the training
    crops): ADD(-S) and median rotation error without a domain gap (sim-to-sim)."""
    import tempfile

    import torch
    from pose import sim_eval

    from texpose.pose.run import load_objects, synth_config_for
    from texpose.pose.synth import synth_bank
    from texpose.pose.train import load_checkpoint, select_objects

    ck = load_checkpoint(ck_path)
    objs, casters = load_objects(ds, obj_ids)
    S = ck["model_config"]["input_size"]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for o, c in zip(objs, casters):
            sub = Path(tmp) / f"obj_{o.obj_id}.pt"
            torch.save(select_objects(ck, [o.obj_id]), sub)
            bank = synth_bank([c.mesh], [o.syms], n, S, 10_000, synth_config_for(ds, views="upper"), progress=False)
            mode = "hybrid" if ck["model_config"]["patch_pnp"] else "pnp"
            out[str(o.obj_id)] = sim_eval(sub, bank, o, c.mesh.vertices, mode)
    return out


def markdown(per_object: dict, title: str) -> str:
    head = "| object | " + " | ".join(c[1] for c in COLS) + " | n |"
    lines = [f"**{title}**", "", head, "|" + "---|" * (len(COLS) + 2)]
    keys = sorted(per_object, key=int)
    for k in keys + ["mean"]:
        if k == "mean":
            r = {c[0]: float(np.nanmean([per_object[j][c[0]] for j in keys])) for c in COLS}
            r["n"] = sum(per_object[j]["n"] for j in keys)
            name = f"**mean of {len(keys)}**"
        else:
            r, name = per_object[k], f"{NAMES.get(int(k), k)} ({k})"
        cells = [format(r[c[0]] * c[2], c[3]) for c in COLS]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {r['n']} |")
    return "\n".join(lines)


def targets(per_object: dict) -> str:
    add = [v["add_s_recall"] for v in per_object.values()]
    dep = float(np.nanmean([v["median_depth_error"] for v in per_object.values()]))  # as the table's mean row
    ok = lambda b: "met" if b else "NOT met"  # noqa: E731
    return (f"targets: mean ADD(-S) {100 * np.mean(add):.1f} % >= 25 %: {ok(np.mean(add) >= 0.25)}; "
            f"every object > 5 %: {ok(min(add) > 0.05)} (lowest {100 * min(add):.1f}); median depth error "
            f"{100 * dep:.1f} % <= 2.5 %: {ok(dep <= 0.025)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-ids", default="1,5,6,8,9,10,11,12")
    ap.add_argument("--preset", default="cpu", choices=["cpu", "gpu"])
    ap.add_argument("--iterations", type=int, help="total training iterations (default: the preset's)")
    ap.add_argument("--per-object", action="store_true", help="one model per object (iterations split evenly)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="PoseTrainConfig overrides, e.g. model.input_size=128, num_synth=1000")
    ap.add_argument("--device", help="cpu or cuda (default: the preset's)")
    ap.add_argument("--threads", type=int, default=None, help="default: all cores")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-dataset", help="a BOP dataset with GT whose train_pbr crops are added (e.g. the scene "
                    "renders of benchmarks/detector.py in OUT/scene_cache/scenes_HASH)")
    ap.add_argument("--dataset", default=str(LMO))
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_pose_dataset"))
    ap.add_argument("--label", help="run folder name (default: from the settings)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO / "benchmarks"))

    from texpose.data.bop import BopDataset
    from texpose.pose.predict import predict_dataset
    from texpose.pose.run import train_pose
    from texpose.runinfo import set_threads, to_jsonable

    threads = set_threads(args.threads)
    ds = BopDataset(args.dataset)
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    cfg = train_config(args, obj_ids)
    label = args.label or (f"{args.preset}_{'per_object' if args.per_object else 'one_model'}_{cfg.iterations}it_"
                           f"{cfg.model.backbone}_{cfg.model.input_size}px_s{args.seed}")
    root = Path(args.out) / label
    groups = [[o] for o in obj_ids] if args.per_object else [obj_ids]
    per_obj_all, per_obj_half, training, sim = {}, {}, {}, {}
    for group in groups:
        run = root / ("model_" + "_".join(map(str, group)))
        gc = replace(cfg, obj_ids=group, model=replace(cfg.model, num_objects=len(group)),
                     iterations=cfg.iterations // len(groups))
        t0 = time.perf_counter()
        ck = train_pose(gc, ds.root, run, args.train_dataset, resume=True, progress=True)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        res = predict_dataset(ck, ds, [2], run / "pred", obj_ids=group, device=gc.device, mode="auto", progress=True)
        ev = evaluate_run(ds, res, group)
        per_obj_all.update(ev["all"])
        per_obj_half.update(ev["test_half"])
        sim.update(sim_heldout(ck, ds, group))
        training["_".join(map(str, group))] = {**train_stats(run), "wall_s_this_call": wall,
                                               "predict_s": time.perf_counter() - t1}
    summary = {"label": label, "threads": threads, "config": to_jsonable(cfg),
               "per_object": args.per_object, "training": training, "all_images": per_obj_all,
               "test_half": per_obj_half, "sim_heldout": sim}
    (root / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    print(markdown(per_obj_all, f"{label}: all images of LM-O scene 2"))
    print(targets(per_obj_all))
    print()
    print(markdown(per_obj_half, f"{label}: the test halves of benchmarks/selfsup.py"))
    print()
    print("held-out ray-cast crops (no domain gap): " + ", ".join(
        f"{NAMES.get(int(k), k)} ADD(-S) {100 * v['add_s_recall']:.0f} % / {v['median_re_deg']:.1f} deg"
        for k, v in sorted(sim.items(), key=lambda kv: int(kv[0]))))
    print()
    for k, t in training.items():
        print(f"training of objects {k}: {t['iterations']} iterations, {t['train_s'] / 60:.1f} min, "
              f"{t['crops_per_s']:.0f} crops/s (median); prediction {t['predict_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
