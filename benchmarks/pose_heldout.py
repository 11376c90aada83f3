"""The pose estimator on its own training distribution first, then on photos (issue 38).

    python benchmarks/pose_heldout.py [--obj-ids 5,9] [--iterations 3000] [--set KEY=JSON ...]
                                      [--recipe cpu|old] [--augment recipe|strong] [--curve-every N]
                                      [--heldout-frames 80] [--label L] [--out DIR]

(1) Held-out renders: ``--heldout-frames`` Blender scene frames (the ``hdri`` recipe that the scene
    renders of training use, CAD colours, one object a frame seen from the upper hemisphere at LM-O's
    distances, random occluders) at poses of a seed no training run uses (777), rendered once and
    cached in OUT/heldout/.
(2) One model of the objects trained with `texpose train-pose`'s recipe (``--recipe old``: the
    settings before issue 38: mild augmentation, procedural backgrounds, one learning rate), with
    ``--set`` overrides (PoseTrainConfig keys, e.g. ``augment.p_dropout=0``, ``num_synth=1000``), for
    ``--iterations`` (the same compute for every variant), in OUT/<label>/.
(3) Per object, on the held-out renders and on LM-O scene 2's photos (../shared/data/lmo), both from
    the jittered GT amodal boxes of every benchmark (seed 0): ADD(-S), median rotation error, median
    |z_pred / z_gt - 1|, proj-2D; OUT/<label>/summary.json and markdown tables.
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
COLS = (("add_s_recall", "ADD(-S) %", 100, ".1f"), ("median_re_deg", "median rot. error, deg", 1, ".1f"),
        ("median_depth_error", "median depth error, %", 100, ".2f"), ("proj2d_recall", "proj-2D %", 100, ".1f"))
HELDOUT_SEED = 777


def old_recipe(cfg):
    """The recipe before issue 38's changes, on today's code where a switch exists for it (mild
    augmentation over procedural backgrounds, point-sampled crops, no amodal mask, one learning rate,
    a fixed bank); what has no switch stays as today's code has it (the light on the camera's side,
    photos prefiltered in predict)."""
    from texpose.pose.config import AugmentConfig

    kw = {}
    fields = getattr(type(cfg), "__dataclass_fields__", {})
    if "encoder_lr" in fields:
        kw["encoder_lr"] = None
    if "supersample" in fields:
        kw["supersample"] = 1
    if "refresh_workers" in fields:
        kw["refresh_workers"] = 0
    if "amodal_mask" in getattr(type(cfg.model), "__dataclass_fields__", {}):
        kw["model"] = replace(cfg.model, amodal_mask=False)
    return replace(cfg, augment=AugmentConfig(), **kw)


def curve_hook(cfg, obj_ids: list[int], every: int, n: int, run: Path):
    """after_step(trainer) for train_pose: every ``every`` iterations (and at the budget) the model on ``n``
    new ray-cast crops per object of the training recipe (seed 10000, none of the training crops), hybrid
    pose (and + silhouette with the amodal mask); appended to run/curve.json, plotted to run/curve.png."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from pose import sim_eval

    from texpose.data.bop import BopDataset
    from texpose.pose.run import load_objects, synth_config_for
    from texpose.pose.synth import synth_bank

    ds = BopDataset(LMO)
    objs, casters = load_objects(ds, obj_ids)
    synth = synth_config_for(ds, views=cfg.views, depth_mm=tuple(cfg.depth_mm), supersample=cfg.supersample)
    held = [synth_bank([c.mesh], [o.syms], n, cfg.model.input_size, 10_000, synth, progress=False)
            for o, c in zip(objs, casters)]
    path = run / "curve.json"
    curve = json.loads(path.read_text()) if path.is_file() else []
    mode = "hybrid" if cfg.model.patch_pnp else "pnp"

    def hook(tr) -> None:
        if tr.iteration % every and tr.progress_fraction() < 1.0:
            return
        if curve and curve[-1]["iteration"] >= tr.iteration:  # resumed past it
            return
        rec = {"iteration": tr.iteration, "train_min": tr.elapsed / 60.0, "mode": mode, "per_object": {
            str(o.obj_id): sim_eval(tr.model, held[i], o, casters[i].mesh.vertices, mode, casters[i], obj_index=i)
            for i, o in enumerate(objs)}}
        curve.append(rec)
        path.write_text(json.dumps(curve, indent=1))
        plot_curve(curve, run / "curve.png")
        print(f"curve: iteration {tr.iteration}, {rec['train_min']:.1f} min: " + "; ".join(
            f"{k} ADD(-S) {100 * v['add_s_recall']:.1f} % / {v['median_re_deg']:.1f} deg / depth "
            f"{100 * v['median_depth_error']:.2f} %" for k, v in rec["per_object"].items()), flush=True)

    return hook


def plot_curve(curve: list[dict], path: Path) -> None:
    """ADD(-S), median rotation and depth errors of each object against training minutes (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [c["train_min"] for c in curve]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.4), dpi=100)
    for oid in curve[0]["per_object"]:
        name = NAMES.get(int(oid), oid)
        r = [c["per_object"][oid] for c in curve]
        l, = axs[0].plot(x, [100 * v["add_s_recall"] for v in r], "o-", label=name)
        axs[1].plot(x, [v["median_re_deg"] for v in r], "o-", color=l.get_color())
        axs[2].plot(x, [100 * v["median_depth_error"] for v in r], "o-", color=l.get_color())
        if "silhouette" in r[0]:
            axs[0].plot(x, [100 * v["silhouette"]["add_s_recall"] for v in r], "s--", color=l.get_color(),
                        label=f"{name} + silhouette")
            axs[2].plot(x, [100 * v["silhouette"]["median_depth_error"] for v in r], "s--", color=l.get_color())
    for ax, t in zip(axs, ("ADD(-S) %", "median rotation error, deg", "median depth error, %")):
        ax.set_xlabel("training minutes")
        ax.set_title(t, fontsize=10)
        ax.grid(alpha=0.3)
    axs[1].set_yscale("log")
    axs[2].set_yscale("log")
    axs[0].legend(fontsize=8)
    fig.suptitle(f"held-out ray-cast crops ({curve[0]['mode']} pose)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def heldout_dataset(obj_ids: list[int], frames: int, out: Path, threads) -> Path:
    from texpose.data.bop import BopDataset
    from texpose.pose.config import PoseTrainConfig
    from texpose.pose.scenes import SceneRenderConfig, render_scenes

    # one object a frame: the renders' other objects take random rotations, the training views (and
    # LineMOD's) come from the upper hemisphere; the random occluders stay
    cfg = SceneRenderConfig(frames=frames, objects=list(obj_ids), objects_per_frame=1, cache_dir=str(out / "heldout"))
    root = render_scenes(BopDataset(LMO), obj_ids, cfg, PoseTrainConfig().depth_mm, HELDOUT_SEED, out, threads)
    for name in ("models", "models_eval"):  # the metrics read the CAD models beside the renders
        if not (root / name).exists() and (LMO / name).is_dir():
            (root / name).symlink_to(LMO / name, target_is_directory=True)
    return root


def variants(ck: Path) -> dict[str, dict]:
    """The ways of turning the maps into a pose that this model supports (predict's keyword arguments)."""
    import inspect

    from texpose.pose.predict import predict_dataset
    from texpose.pose.train import load_checkpoint  # as data only: a checkpoint never runs code

    mc = load_checkpoint(ck)["model_config"]
    out = {"hybrid": {"mode": "hybrid"}, "pnp": {"mode": "pnp"}}
    if "refine" in inspect.signature(predict_dataset).parameters:  # today's code (the old one has neither)
        from texpose.pose.pnp import PnPConfig

        out = {k: {**v, "refine": "none"} for k, v in out.items()}
        out["pnp, eroded 1 px"] = {"mode": "pnp", "refine": "none", "pnp": PnPConfig(erode=1)}
        if mc.get("amodal_mask"):
            out["hybrid + silhouette"] = {"mode": "hybrid", "refine": "silhouette"}
            out["pnp + silhouette"] = {"mode": "pnp", "refine": "silhouette"}
    return out


def evaluate_on(ck: Path, ds, scene_id: int, split: str, obj_ids: list[int], out: Path) -> dict:
    from texpose.data.results import read_results
    from texpose.eval.evaluate import EvalConfig, evaluate
    from texpose.pose.predict import predict_dataset

    res_all = {}
    for name, kw in variants(ck).items():
        t0 = time.perf_counter()
        res = predict_dataset(ck, ds, [scene_id], out / name.replace(" ", "_").replace(",", ""), split=split,
                              obj_ids=obj_ids, progress=False, **kw)
        dt = time.perf_counter() - t0
        ests = read_results(res)
        rep = evaluate(ds, ests, EvalConfig(split=split, scene_ids=[scene_id], obj_ids=obj_ids)).to_json()
        res_all[name] = {"per_object": rep["per_object"], "predict_s": dt, "n_estimates": len(ests)}
    return res_all


def markdown(per_object: dict, title: str) -> str:
    lines = [f"**{title}**", "", "| object | " + " | ".join(c[1] for c in COLS) + " | n |",
             "|" + "---|" * (len(COLS) + 2)]
    keys = sorted(per_object, key=int)
    for k in keys + ["mean"]:
        if k == "mean":
            r = {c[0]: float(np.nanmean([per_object[j][c[0]] for j in keys])) for c in COLS}
            r["n"], name = sum(per_object[j]["n"] for j in keys), f"**mean of {len(keys)}**"
        else:
            r, name = per_object[k], f"{NAMES.get(int(k), k)} ({k})"
        lines.append(f"| {name} | " + " | ".join(format(r[c[0]] * c[2], c[3]) for c in COLS) + f" | {r['n']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    global LMO
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-ids", default="5,9")
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--recipe", choices=["cpu", "old"], default="cpu")
    ap.add_argument("--augment", choices=["recipe", "strong"], default="recipe",
                    help="strong: GDR-Net-strength augmentation over photo backgrounds (texpose.pose.config.strong_augment)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="PoseTrainConfig overrides")
    ap.add_argument("--heldout-frames", type=int, default=80)
    ap.add_argument("--curve-every", type=int, default=0, help="a learning curve: every N iterations, the model "
                    "on --curve-crops new ray-cast crops per object (OUT/<label>/curve.json, curve.png)")
    ap.add_argument("--curve-crops", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--label", default=None)
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_pose_heldout"))
    ap.add_argument("--dataset", default=None, help="the BOP dataset of the models and photos (LM-O)")
    ap.add_argument("--scene-id", type=int, default=2, help="the photos' scene in --dataset (test split)")
    args = ap.parse_args(argv)
    if args.dataset and Path(args.dataset).resolve() != LMO:
        LMO = Path(args.dataset).resolve()
        NAMES.clear()  # LM-O's object names do not name another dataset's objects

    from texpose.config import from_dict, merge, parse_overrides
    from texpose.data.bop import BopDataset
    from texpose.pose.config import PoseTrainConfig, pose_recipe
    from texpose.pose.run import train_pose
    from texpose.runinfo import set_threads, to_jsonable

    threads = set_threads(args.threads)
    out = Path(args.out)
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    cfg = pose_recipe("cpu")
    if args.recipe == "old":
        cfg = old_recipe(cfg)
    if args.augment == "strong":
        from texpose.pose.config import strong_augment

        cfg = replace(cfg, augment=strong_augment())
    cfg = from_dict(PoseTrainConfig, merge(to_jsonable(cfg), parse_overrides(args.set)), where="--set")
    cfg = replace(cfg, obj_ids=obj_ids, model=replace(cfg.model, num_objects=len(obj_ids)), seed=args.seed,
                  threads=threads, iterations=args.iterations)
    label = args.label or f"{args.recipe}_{args.iterations}it_s{args.seed}"
    run = out / label
    held_root = heldout_dataset(obj_ids, args.heldout_frames, out, threads)
    hook = curve_hook(cfg, obj_ids, args.curve_every, args.curve_crops, run) if args.curve_every > 0 else None
    t0 = time.perf_counter()
    ck = train_pose(cfg, LMO, run, resume=True, progress=True, after_step=hook)
    wall = time.perf_counter() - t0
    hist = json.loads((run / "history.json").read_text())
    held = evaluate_on(ck, BopDataset(held_root), 0, "train_pbr", obj_ids, run / "pred_heldout")
    photos = evaluate_on(ck, BopDataset(LMO), args.scene_id, "test", obj_ids, run / "pred_lmo")
    summary = {"label": label, "config": to_jsonable(cfg), "threads": threads, "heldout_root": str(held_root),
               "train_s": float(hist[-1]["elapsed_s"]), "wall_s_this_call": wall,
               "crops_per_s": float(np.median([h["crops_per_s"] for h in hist])), "heldout": held, "lmo": photos}
    (run / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    for name in held:
        print(markdown(held[name]["per_object"], f"{label}, {name}: held-out Blender renders "
                                                  f"({args.heldout_frames} frames)"))
        print()
        print(markdown(photos[name]["per_object"], f"{label}, {name}: photos of scene {args.scene_id}"))
        print(f"prediction {held[name]['predict_s'] / max(held[name]['n_estimates'], 1) * 1000:.0f} ms per "
              f"held-out crop\n")
    print(f"training {summary['train_s'] / 60:.1f} min, {summary['crops_per_s']:.0f} crops/s (median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
