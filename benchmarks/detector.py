"""The 2D detector trained on renders only, on every real LM-O image (issue 25).

    python benchmarks/detector.py [--obj-ids 1,5,6,8,9,10,11,12] [--frames 400] [--iterations 3000]
                                  [--pose-model 9=runs/.../checkpoint.pt ...] [--threads 2] [--out DIR]

(1) `texpose train-detector`'s recipe (texpose.pose.detector.config.DetectorTrainConfig): Blender scene
    renders of the dataset's 8 CAD models (cached by their settings in OUT/scene_cache, shared), CenterNet
    on the ImageNet-pretrained EfficientNet-Lite0 at 320 x 240. No real image is read by training.
(2) Detection on all 200 images of ../shared/data/lmo scene 2: AP (IoU 0.5:0.95), AP50, AP75 and
    recall@0.5 per object on the BOP'19 targets (texpose.eval.detections), seconds per 640 x 480 image.
(3) With ``--pose-model OBJ=CKPT`` (a train-pose checkpoint of that object, e.g. of
    benchmarks/pose_dataset.py --per-object): its ADD(-S) / proj-2D on the same images in the detector's
    boxes against the jittered GT boxes of every other benchmark (the baseline of this run) and the ratio.

Prints markdown tables with the targets of issue 25 (mean AP50 >= 0.75, recall@0.5 >= 0.85, training
<= 90 min, inference <= 0.5 s per image); writes OUT/summary.json.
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
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}


def pose_in_boxes(ds, ck: str, oid: int, dets, out: Path) -> dict:
    """ADD(-S) and proj-2D of a pose model in the detector's boxes and in the jittered GT boxes."""
    from texpose.data.results import read_results
    from texpose.eval.evaluate import EvalConfig, evaluate
    from texpose.pose.predict import predict_dataset

    res = {}
    for tag, boxes in (("gt-jitter", None), ("detector", [d for d in dets if d.obj_id == oid])):
        path = predict_dataset(ck, ds, [2], out / tag, detections=boxes, obj_ids=[oid], mode="auto", progress=False)
        rep = evaluate(ds, read_results(path), EvalConfig(scene_ids=[2], obj_ids=[oid])).per_object[oid]
        res[tag] = {k: rep[k] for k in ("add_s_recall", "proj2d_recall", "median_re_deg", "n")}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-ids", default="1,5,6,8,9,10,11,12")
    ap.add_argument("--frames", type=int, help="scene renders (default: the recipe's)")
    ap.add_argument("--iterations", type=int, help="training iterations (default: the recipe's)")
    ap.add_argument("--pose-model", action="append", default=[], metavar="OBJ=CKPT")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", default=str(LMO))
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_detector"))
    args = ap.parse_args(argv)

    from texpose.data.bop import BopDataset
    from texpose.data.detections import write_detections
    from texpose.eval.detections import detection_table, evaluate_detections
    from texpose.pose.detector.config import DetectorTrainConfig
    from texpose.pose.detector.infer import Detector, detect_dataset
    from texpose.pose.detector.run import train_detector
    from texpose.runinfo import set_threads, to_jsonable

    threads = set_threads(args.threads)
    ds = BopDataset(args.dataset)
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    cfg = DetectorTrainConfig(obj_ids=obj_ids, seed=args.seed, threads=args.threads)
    cfg = replace(cfg, model=replace(cfg.model, num_classes=len(obj_ids)),
                  scenes=replace(cfg.scenes, cache_dir=str(Path(args.out) / "scene_cache"),
                                 frames=args.frames or cfg.scenes.frames),
                  iterations=args.iterations or cfg.iterations)
    root = Path(args.out) / f"det_{cfg.scenes.frames}f_{cfg.iterations}it_s{args.seed}"
    t0 = time.perf_counter()
    ck = train_detector(cfg, ds.root, root, progress=True)
    wall = time.perf_counter() - t0
    hist = json.loads((root / "history.json").read_text())
    det = Detector(ck)
    dets = detect_dataset(det, ds, [2], progress=True)
    write_detections(root / "detections_lmo_scene2.json", dets)
    ev = evaluate_detections(dets, ds, scene_ids=[2], obj_ids=obj_ids)
    secs = float(np.median([d.time for d in dets])) if dets else float("nan")
    summary = {"config": to_jsonable(cfg), "threads": threads, "train_s": float(hist[-1]["elapsed_s"]),
               "wall_s_this_call": wall, "seconds_per_image": secs, "detection": ev}
    print(f"**detector {root.name}: LM-O scene 2, {ev['n_images']} images, {ev['targets']}**\n")
    print(detection_table(ev))
    m = ev["mean"]
    ok = lambda b: "met" if b else "NOT met"  # noqa: E731
    print(f"\ntargets: mean AP50 {m['ap50']:.2f} >= 0.75: {ok(m['ap50'] >= 0.75)}; recall@0.5 {m['recall50']:.2f} "
          f">= 0.85: {ok(m['recall50'] >= 0.85)}; training {hist[-1]['elapsed_s'] / 60:.1f} min <= 90: "
          f"{ok(hist[-1]['elapsed_s'] <= 5400)}; inference {secs:.3f} s per image <= 0.5: {ok(secs <= 0.5)}")
    poses = {}
    for item in args.pose_model:
        oid, path = item.split("=", 1)
        poses[oid] = pose_in_boxes(ds, path, int(oid), dets, root / f"pose_{oid}")
    if poses:
        print("\n| object | boxes | ADD(-S) | proj-2D | median rot. error, deg | ADD(-S) ratio to GT boxes |")
        print("|---|---|---|---|---|---|")
        for oid, r in poses.items():
            base = r["gt-jitter"]["add_s_recall"]
            for tag, v in r.items():
                ratio = v["add_s_recall"] / base if base else float("nan")
                print(f"| {NAMES.get(int(oid), oid)} ({oid}) | {tag} | {100 * v['add_s_recall']:.1f} | "
                      f"{100 * v['proj2d_recall']:.1f} | {v['median_re_deg']:.1f} | {ratio:.2f} |")
        summary["pose"] = poses
    (root / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
