"""Self-supervision benchmark on real LM-O images (issue 6, the paper's Table 2 / Fig. 3 left).

    python benchmarks/selfsup.py [--obj-ids 1,5,9,12] [--preset tiny|cpu|gpu] [--threads 1] [--out DIR]
                                 [--pose-model CKPT | --shared-model]
                                 [--set KEY=JSON ...] [--methods texpose,gt,pseudo]

For each object, the images of ../shared/data/lmo scene 2 that show it (visib_fract > 0.1)
are split into two interleaved halves: even positions train (unlabelled), odd positions test.
Per object the loop (`texpose.pipeline.run_selfsup`) runs as:

  (a) synthetic-only: f_theta pretrained on Blender renders and ray-cast crops of the CAD model
      (eval/syn of (b));
  (b) TexPose: predict -> learn texture -> bake -> ray cast crops of the baked model -> fine-tune;
  (c) GT-fed loop: the same with the GT poses and masks of the train images (upper bound);
  (d) pseudo-pose: render-and-compare refined predictions as labels of the real crops;
  (a') the control: (a) fine-tuned as (b) is, on ray-cast crops of the CAD model instead of the baked texture
       (what the fine-tuning gives without the texture).

With ``--pose-model`` (one model of all the objects, `texpose train-pose` / benchmarks/pose_dataset.py)
every object's (a) is that model restricted to the object, and no loop pretrains its own;
``--shared-model`` has the first object's loop pretrain that model (of all ``--obj-ids``) for the others.
(b), (c) and (d) share the pretrained model of (b) (``pose_model``), so every method starts from
the same f_theta and sees the same jittered GT boxes. Every run is cached (a rerun skips what is
done). Prints markdown tables: ADD(-S), proj-2D and 5cm5deg recall of (a)-(d) with the paper's
LM-O numbers (TexPose, Chen et al., CVPR 2023: its Occluded LINEMOD results), the gain of (b)
over (a), the median rotation error and depth ratio z_pred / z_gt, and the wall time of each stage; writes
OUT/summary.json (later calls with the same settings add their objects and methods to it) and
OUT/recall_obj_KK.png (ADD(-S) recall curves of (a)-(d)). With the loop's ``depth_calibration``
(default), (a) and every method also appear with their label-free depth factor ("+ depth cal",
summary keys syn_cal, texpose_cal, ...), and a second gain column gives (b) + cal - (a).

Presets: ``tiny`` (a smoke test: minutes per object), ``cpu`` (the config defaults: about an hour
per object and method on 2 cores), ``gpu`` (the larger settings of texpose/pipeline/config.py).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()

# ADD(-S) recall (%, 0.1 x diameter) on LM-O from the paper (TexPose, Chen et al., CVPR 2023, its
# Occluded LINEMOD table): GDR-Net trained on synthetic data only -> TexPose self-supervised
PAPER = {1: (44.0, 60.5), 5: (83.9, 93.4), 6: (49.1, 56.1), 8: (88.5, 92.5), 9: (15.0, 55.5),
         10: (33.9, 46.0), 11: (75.0, 82.8), 12: (34.0, 46.5)}
PAPER_MEAN = (52.9, 66.7)
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox*", 11: "glue*", 12: "holepuncher"}

PRESETS = {  # config overrides (texpose/pipeline/config.py)
    "tiny": {"pose": {"num_synth": 200, "minutes": None, "iterations": 60, "batch_size": 16},
             "texture": {"pretrain": {"iters": 20}, "train": {"iters": 30}}, "bake": {"resolution": 128},
             "render": {"crop": {"size": 64}, "samples": 2},
             "finetune": {"minutes": None, "iterations": 20, "textured_crops": 16}, "report": {"overlay_frames": 2},
             "pseudo": {"max_evals": 40},
             "detect": {"scenes": {"frames": 16, "objects_per_frame": 3, "render": {"samples": 2}},
                        "iterations": 30, "batch_size": 4}},
    "cpu": {},
    "gpu": {"device": "cuda",  # the pose part is texpose train-pose --preset gpu (texpose.pose.config.pose_recipe)
            "pose": {"num_synth": 4000, "model": {"input_size": 256, "backbone": "efficientnet-lite0"},
                     "iterations": 30000, "batch_size": 64},
            "texture": {"pretrain": {"iters": 20000}, "train": {"iters": 20000}}, "bake": {"resolution": 1024},
            "render": {"device": "cuda", "crop": {"size": 256}, "samples": 32, "denoise": "oidn"},
            "finetune": {"iterations": 10000, "textured_crops": 4000}},
}
METHODS = {"texpose": "(b) TexPose", "gt": "(c) GT-fed loop", "pseudo": "(d) pseudo-pose",
           "cad": "(a') CAD fine-tune"}
CAL = "_cal"  # suffix: the same model with its label-free depth factor (config depth_calibration)


def _label(method: str, syn: str = "(a) syn-only") -> str:
    base = method.removesuffix(CAL)
    return ({"syn": syn} | METHODS)[base] + (" + depth cal" if method.endswith(CAL) else "")


def split_images(ds, scene_id: int, obj_id: int, min_visib: float = 0.1, max_images: int | None = None):
    """Images showing the object (scene_gt_info visib_fract), interleaved halves: (train, test)."""
    scene = ds.scene(scene_id)
    ims = sorted(im for im, infos in (scene.gt_info or {}).items()
                 if any(g.obj_id == obj_id and inf.visib_fract > min_visib
                        for g, inf in zip(scene.gt.get(im, []), infos)))
    if max_images:
        ims = ims[:max_images]
    return ims[0::2], ims[1::2]


def _stage_result(out: Path, stage: str) -> dict:
    return json.loads((out / stage / ".done.json").read_text())["result"]


def train_stats(out: Path) -> dict:
    """Iterations and median crops/s of pretraining and of each loop's fine-tuning (their history.json).

    With a wall-clock budget (``--set pose.minutes=15``) these say how far a run got on this machine."""
    stats = {}
    for h in [out / "pretrain" / "history.json"] + sorted(out.glob("loop*/finetune/history.json")):
        if h.is_file() and (rows := json.loads(h.read_text())):
            stats[str(h.parent.relative_to(out))] = {
                "iterations": int(rows[-1]["iteration"]),
                "crops_per_s": float(np.median([r["crops_per_s"] for r in rows if "crops_per_s" in r] or [np.nan]))}
    return stats


def texture_scores(ds, scene_id: int, obj_id: int, test_ims: list[int], models: dict[str, str]) -> dict:
    """Masked PSNR (dB) of each model's colours (ray cast unlit at the GT poses: the CAD's, a baked texture's)
    against the test photos, inside the object's visible mask (z-buffered from the scene's annotated models;
    the benchvise, which has no model, is not masked out), over all test photos' pixels together."""
    from texpose.data.gt_masks import compute_image_masks
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster

    scene = ds.scene(scene_id)
    casters = {}
    pred = {name: [] for name in models}
    real = []
    for im in test_ims:
        gts = scene.gt.get(im, [])
        for g in gts:
            if g.obj_id not in casters:
                casters[g.obj_id] = MeshRaycaster(load_mesh(ds.model_path(g.obj_id)))
        K, H, W = scene.camera(im).cam_K, ds.camera.height, ds.camera.width
        res = compute_image_masks(casters, [g.obj_id for g in gts], [g.T_m2c for g in gts], K, H, W)
        for g, r in zip(gts, res):
            if g.obj_id != obj_id or not r.mask_visib.any():
                continue
            m = r.mask_visib
            real.append(scene.rgb(im)[m].astype(np.float64) / 255.0)
            for name, path in models.items():
                key = ("model", path)
                if key not in casters:
                    casters[key] = MeshRaycaster(load_mesh(path))
                pred[name].append(casters[key].render(g.T_m2c, K, H, W, with_color=True).color[m])
    if not real:
        return {}
    t = np.concatenate(real)
    return {name: float(10 * np.log10(1.0 / max(np.mean((np.concatenate(p) - t) ** 2), 1e-12)))
            for name, p in pred.items()}


def shared_detector(args, ds, obj_ids: list[int], overrides: dict, root: Path) -> str:
    """--detector, or one detector of all the objects (the loop's detect.* settings and overrides),
    trained once in ROOT/detector and given to every run."""
    if args.detector:
        return str(Path(args.detector).resolve())
    from dataclasses import replace

    from texpose.config import from_dict, merge
    from texpose.pose.detector.config import DetectorTrainConfig
    from texpose.pose.detector.run import train_detector
    from texpose.runinfo import to_jsonable

    base = to_jsonable(DetectorTrainConfig())
    cfg = from_dict(DetectorTrainConfig, merge(base, overrides.get("detect", {})), where="--set detect")
    cfg = replace(cfg, obj_ids=obj_ids, seed=args.seed, threads=args.threads,
                  model=replace(cfg.model, num_classes=len(obj_ids)))
    return str(train_detector(cfg, ds.root, root / "detector"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-ids", default="1,5,9,12")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    ap.add_argument("--methods", default="texpose,gt,pseudo,cad",
                    help="subset of texpose,gt,pseudo,cad (texpose first; cad: (a) fine-tuned alike on crops of the "
                         "CAD colours, the control of what the texture adds)")
    ap.add_argument("--max-images", type=int, default=None, help="use only the first N images showing the object")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="config overrides, dotted for a stage's keys (e.g. pose.minutes=30)")
    ap.add_argument("--pose-model", help="a train-pose checkpoint that knows the objects (one model of the dataset, "
                    "e.g. benchmarks/pose_dataset.py's): every object's loop starts from it (restricted to the "
                    "object) instead of pretraining its own")
    ap.add_argument("--shared-model", action="store_true",
                    help="one pretrained model of all --obj-ids (config pose_objects), trained by the first "
                         "object's loop in OUT/PRESET/models (models_dir) and reused by the others")
    ap.add_argument("--boxes", choices=["gt-jitter", "detector"], default="gt-jitter",
                    help="boxes of the real images: the jittered GT boxes of the tables so far (a benchmark-only "
                         "label, the default here), or a detector trained on renders (the loop's default): one "
                         "detector of all --obj-ids in OUT/PRESET/detector unless --detector")
    ap.add_argument("--detector", help="a train-detector checkpoint (with --boxes detector)")
    ap.add_argument("--dataset", default=str(LMO))
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_selfsup"))
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    from texpose.data.bop import BopDataset
    from texpose.eval.plots import plot_recall_curves
    from texpose.config import merge, parse_overrides
    from texpose.pipeline import config_from_dict, run_selfsup

    ds = BopDataset(args.dataset)
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if methods[0] != "texpose":
        methods = ["texpose"] + [m for m in methods if m != "texpose"]
    overrides = merge(PRESETS[args.preset], parse_overrides(args.set))
    root = Path(args.out) / args.preset
    summary = _load_summary(root / "summary.json", {"preset": args.preset, "threads": args.threads,
                                                    "seed": args.seed, "max_images": args.max_images,
                                                    "dataset": args.dataset, "overrides": overrides,
                                                    "pose_model": args.pose_model,
                                                    "shared_model": args.shared_model, "boxes": args.boxes})
    detector = shared_detector(args, ds, obj_ids, overrides, root) if args.boxes == "detector" else None
    for oid in obj_ids:
        train, test = split_images(ds, 2, oid, max_images=args.max_images)
        rec = summary["objects"].get(oid, {"methods": {}, "timings": {}})
        rec.update(train_images=len(train), test_images=len(test))
        pre_ck = None
        for m in methods:
            out = root / f"obj_{oid:06d}" / m
            d = merge({"dataset": args.dataset, "scene_id": 2, "obj_ids": [oid], "train_images": train,
                       "test_images": test, "out": str(out), "scheme": m, "threads": args.threads,
                       "seed": args.seed, "predict": {"boxes": args.boxes}, "detector": detector}, overrides)
            if args.shared_model and not args.pose_model:
                d.update(pose_objects=obj_ids, models_dir=str(root / "models"))
            if m != "texpose" or args.pose_model:
                d["pose_model"] = pre_ck if m != "texpose" else str(Path(args.pose_model).resolve())
            t0 = time.perf_counter()
            s = run_selfsup(config_from_dict(d, where=f"benchmark obj {oid} {m}"))
            wall = time.perf_counter() - t0
            if m == "texpose":
                pre_ck = s["metrics"]["checkpoints"]["syn"]
                rec["methods"]["syn"] = {"metrics": s["metrics"]["syn"]["per_object"][str(oid)],
                                         "curve": _stage_result(out, "eval/syn")["curves"].get(str(oid))}
            rec["methods"][m] = {"metrics": s["metrics"]["selfsup"]["per_object"][str(oid)],
                                 "curve": _stage_result(out, "eval/selfsup")["curves"].get(str(oid)),
                                 "wall_s_this_call": wall}
            cal = s["metrics"].get("calibrated")
            calibrated = ([("syn", "eval/syn", "syn")] if m == "texpose" else []) + [("selfsup", "eval/selfsup", m)]
            for key, ev, meth in calibrated if cal else ():
                factor = cal["calibration"][key]["objects"].get(str(oid), {}).get("scale")
                rec["methods"][meth + CAL] = {"metrics": cal[key]["per_object"][str(oid)], "depth_factor": factor,
                                              "curve": _stage_result(out, ev)["calibrated"]["curves"].get(str(oid))}
            if "per_loop" in s["metrics"]:  # --set loops=K: every loop's model on the test images
                rec["methods"][m]["per_loop"] = [{"loop": r["loop"], "metrics": r["per_object"][str(oid)]}
                                                 for r in s["metrics"]["per_loop"]]
            rec["timings"][m] = {k: v["wall_s"] for k, v in s["timings"].items()}
            rec.setdefault("training", {})[m] = train_stats(out)
        textures = {"cad": str(ds.model_path(oid))}
        for m in ("texpose", "gt"):
            baked = root / f"obj_{oid:06d}" / m / "loop1" / "texture" / f"obj_{oid:06d}" / f"obj_{oid:06d}.ply"
            if m in methods and baked.is_file():
                textures[m] = str(baked)
        rec["texture_psnr_db"] = texture_scores(ds, 2, oid, test, textures)
        curves = {_label(k, "(a) synthetic-only"): (np.asarray(v["curve"][0]), np.asarray(v["curve"][1]))
                  for k, v in rec["methods"].items() if v.get("curve")}
        if curves:
            plot_recall_curves(curves, root / f"recall_obj_{oid:02d}.png")
        summary["objects"][oid] = rec
        (root / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    run = {m for rec in summary["objects"].values() for m in rec["methods"]}
    print(markdown(summary, [m for m in METHODS if m in run]))
    return 0


def _load_summary(path: Path, head: dict) -> dict:
    """OUT/summary.json of earlier calls with the same settings (``head``), or a new one.

    Calls that run other objects or methods add to it, so the tables cover everything run so far."""
    head = json.loads(json.dumps(head, default=float))  # as it reads back: tuples -> lists
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise SystemExit(f"{path}: not valid JSON ({e}); remove it to start a new summary")
        if all(old.get(k) == v for k, v in head.items()):
            return {**head, "objects": {int(k): v for k, v in old.get("objects", {}).items()}}
        print(f"note: {path} was written with other settings; it is replaced")
    return {**head, "objects": {}}


def _pct(x):
    return f"{100 * x:.1f}" if x is not None else "-"


def _metric(rec: dict, method: str, metric: str) -> float | None:
    """One method's metric of one object's record, None where it was not run (or not measured)."""
    return rec["methods"].get(method, {}).get("metrics", {}).get(metric)


def _gain_cells(vals: dict, cal: bool) -> str:
    """'gain (b)-(a) |' [+ 'gain (b)+cal-(a) |'] table cells; '-' where a value is missing."""
    out = ""
    for b in ["texpose"] + (["texpose" + CAL] if cal else []):
        g = (vals[b] - vals["syn"]) if None not in (vals.get(b), vals.get("syn")) else None
        out += f" {_pct(g) if g is not None else '-'} |"
    return out


def markdown(summary: dict, methods: list[str]) -> str:
    cols = ["syn"] + methods
    cols += [c + CAL for c in cols if any(c + CAL in rec["methods"] for rec in summary["objects"].values())]
    head = {c: _label(c) for c in cols}
    lines = [f"Preset `{summary['preset']}`, {summary['threads']} thread(s) per process; LM-O scene 2, "
             f"half of the images showing each object for (unlabelled) training, the other half for test.", ""]
    for metric, title in (("add_s_recall", "ADD(-S) recall @0.1d, %"), ("proj2d_recall", "proj-2D recall @5px, %"),
                          ("cm5deg5_recall", "5cm5deg recall, %"),
                          ("ar", "BOP'19 AR (no depth here: mean of AR_MSSD and AR_MSPD), %")):
        paper = metric == "add_s_recall"
        cal = "texpose" + CAL in cols
        hdr = "| object | train/test | " + " | ".join(head[c] for c in cols) + " | gain (b)-(a) |" \
            + (" gain (b) + cal - (a) |" if cal else "")
        if paper:
            hdr += " paper syn | paper TexPose | paper gain |"
        lines += [f"**{title}**", "", hdr, "|" + "---|" * (hdr.count("|") - 1)]
        means = {c: [] for c in cols}
        for oid, rec in summary["objects"].items():
            oid = int(oid)
            vals = {c: _metric(rec, c, metric) for c in cols}
            for c in cols:
                if vals[c] is not None:
                    means[c].append(vals[c])
            row = (f"| {oid} {NAMES.get(oid, '')} | {rec['train_images']}/{rec['test_images']} | "
                   + " | ".join(_pct(vals[c]) for c in cols) + " |" + _gain_cells(vals, cal))
            if paper:
                p = PAPER.get(oid)
                row += (f" {p[0]:.1f} | {p[1]:.1f} | {p[1] - p[0]:+.1f} |" if p else " - | - | - |")
            lines.append(row)
        mv = {c: (float(np.mean(v)) if v else None) for c, v in means.items()}
        row = "| mean | | " + " | ".join(_pct(mv[c]) for c in cols) + " |" + _gain_cells(mv, cal)
        if paper:
            row += f" {PAPER_MEAN[0]:.1f} (8 obj) | {PAPER_MEAN[1]:.1f} | +{PAPER_MEAN[1] - PAPER_MEAN[0]:.1f} |"
        lines += [row, ""]
    # the learned textures on the test photos at their GT poses
    if any(rec.get("texture_psnr_db") for rec in summary["objects"].values()):
        lines += ["**Texture on the test photos** (masked PSNR at the GT poses, dB: the CAD colours, the texture "
                  "learned by (b) from its labels, by (c) from the GT poses)", "",
                  "| object | CAD | (b) | (c) |", "|---|---|---|---|"]
        for oid, rec in summary["objects"].items():
            t = rec.get("texture_psnr_db", {})
            lines.append(f"| {oid} {NAMES.get(int(oid), '')} | "
                         + " | ".join(f"{t[k]:.2f}" if k in t else "-" for k in ("cad", "texpose", "gt")) + " |")
        lines.append("")
    # where the errors are: rotation, and depth bias (z_pred / z_gt away from 1)
    for metric, title, fmt in (("median_re_deg", "median rotation error, deg", "{:.1f}"),
                               ("median_z_ratio", "median z_pred / z_gt", "{:.3f}"),
                               ("median_depth_error", "median depth error |z_pred / z_gt - 1|", "{:.2%}")):
        hdr = "| object | " + " | ".join(head[c] for c in cols) + " |"
        lines += [f"**{title}**", "", hdr, "|" + "---|" * (len(cols) + 1)]
        for oid, rec in summary["objects"].items():
            vals = [_metric(rec, c, metric) for c in cols]
            lines.append(f"| {oid} {NAMES.get(int(oid), '')} | "
                         + " | ".join("-" if v is None else fmt.format(v) for v in vals) + " |")
        lines.append("")
    # loops > 1: does each loop help?
    rows = [(oid, m, r) for oid, rec in summary["objects"].items() for m, v in rec["methods"].items()
            for r in v.get("per_loop", [])]
    if rows:
        lines += ["**Per loop** ((a) is loop 0)", "", "| object | method | loop | ADD(-S) % | proj-2D % | 5cm5deg % | "
                  "median rotation error, deg | median z_pred / z_gt |", "|" + "---|" * 8]
        for oid, m, r in rows:
            x = r["metrics"]
            lines.append(f"| {oid} {NAMES.get(int(oid), '')} | {m} | {r['loop']} | {_pct(x.get('add_s_recall'))} | "
                         f"{_pct(x.get('proj2d_recall'))} | {_pct(x.get('cm5deg5_recall'))} | "
                         f"{x.get('median_re_deg', float('nan')):.1f} | {x.get('median_z_ratio', float('nan')):.3f} |")
        lines.append("")
    # wall time per stage
    stages: list[str] = []
    for rec in summary["objects"].values():
        for m, t in rec["timings"].items():
            for k in t:
                base = k.split("/obj_")[0]
                if base not in stages:
                    stages.append(base)
    lines += ["**Wall time per stage, s** (per object and method; 'given' = shared pretrained model)", "",
              "| object | method | " + " | ".join(stages) + " | total |", "|" + "---|" * (len(stages) + 3)]
    for oid, rec in summary["objects"].items():
        for m, t in rec["timings"].items():
            agg = {}
            for k, v in t.items():
                agg[k.split("/obj_")[0]] = agg.get(k.split("/obj_")[0], 0.0) + v
            lines.append(f"| {oid} | {m} | " + " | ".join(f"{agg[s]:.0f}" if s in agg else "-" for s in stages)
                         + f" | {sum(agg.values()):.0f} |")
    rows = [(oid, m, k, v) for oid, rec in summary["objects"].items()
            for m, t in rec.get("training", {}).items() for k, v in t.items()]
    if rows:
        lines += ["", "**Training reached** (time-boxed: slower machines get fewer iterations)", "",
                  "| object | method | stage | iterations | median crops/s |", "|---|---|---|---|---|"]
        lines += [f"| {oid} | {m} | {k} | {v['iterations']} | {v['crops_per_s']:.0f} |" for oid, m, k, v in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
