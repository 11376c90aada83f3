"""`texpose train-detector` and `texpose detect`."""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from ...config import default_of
from ...data.bop import BopDataset
from ...data.io import DataError, parse_id_list
from ..scenes import add_scene_execution_arguments, apply_scene_execution_arguments
from .config import DetectConfig, DetectorTrainConfig


def add_detector_parsers(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train-detector", help="train a 2D detector (CenterNet) on Blender scene renders",
                       description="Train a single-stage 2D detector (amodal box + score per object) on renders of "
                                   "the dataset's CAD models (cached, shared with train-pose) and/or a BOP dataset "
                                   "with ground truth. No real image of --dataset is read.")
    t.add_argument("--dataset", required=True, help="BOP dataset with models/ and camera.json (the renders' camera)")
    t.add_argument("--obj-ids", required=True, help="objects, e.g. 1,5,9 (one heat map each)")
    t.add_argument("--out", required=True, help="output folder (checkpoint.pt, loss_curve.png, run info)")
    t.add_argument("--scene-frames", type=int, default=DetectorTrainConfig().scenes.frames,
                   help="Blender scene frames to render (or reuse); 0 with --train-dataset for none")
    t.add_argument("--objects-per-frame", type=int, default=DetectorTrainConfig().scenes.objects_per_frame)
    t.add_argument("--scene-recipe", default=DetectorTrainConfig().scenes.recipe, help="hdri | room | images | plain | physics")
    sc = DetectorTrainConfig().scenes
    t.add_argument("--distractors", default=f"{sc.distractors[0]},{sc.distractors[1]}", metavar="MIN,MAX",
                   help="object-sized random primitives per scene frame beside / behind the objects")
    t.add_argument("--scene-cache", metavar="DIR", help="folder of cached scene renders (default OUT/scene_renders)")
    add_scene_execution_arguments(t)
    t.add_argument("--backgrounds", help="photo folder of the images / room recipes")
    t.add_argument("--train-dataset", help="BOP dataset with GT to train on as well (e.g. a train_pbr download)")
    t.add_argument("--train-split", default="train_pbr")
    t.add_argument("--train-scenes", help="scene ids of --train-dataset; default: all of the split")
    m = DetectorTrainConfig().model
    t.add_argument("--input-size", default=f"{m.input_width}x{m.input_height}", metavar="WxH",
                   help="network input: every frame resized to this (sides multiples of 16)")
    t.add_argument("--iterations", type=int, default=default_of(DetectorTrainConfig, "iterations"))
    t.add_argument("--batch-size", type=int, default=default_of(DetectorTrainConfig, "batch_size"))
    t.add_argument("--lr", type=float, default=default_of(DetectorTrainConfig, "lr"))
    t.add_argument("--device", default="cpu")
    t.add_argument("--threads", type=int)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--no-resume", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=run_train_detector)

    d = sub.add_parser("detect", help="2D detections of a trained detector (BOP/COCO detections JSON)",
                       description="Detect the objects in full images; writes the JSON list that texpose predict "
                                   "--detections reads. With GT in the dataset, --eval prints AP50 per object.")
    d.add_argument("--checkpoint", required=True, help="train-detector checkpoint.pt")
    d.add_argument("--dataset", required=True)
    d.add_argument("--split", default="test")
    d.add_argument("--scene-id", type=int, action="append", required=True, help="scene id (repeatable)")
    d.add_argument("--images", help="image ids '3,8,17' or @FILE (a file of ids); default: every image of the scene")
    d.add_argument("--out", required=True, help="detections JSON to write")
    d.add_argument("--top-k", type=int, default=default_of(DetectConfig, "top_k"),
                   help="detections kept per object and image")
    d.add_argument("--min-score", type=float, default=default_of(DetectConfig, "min_score"))
    d.add_argument("--nms-iou", type=float, default=default_of(DetectConfig, "nms_iou"))
    d.add_argument("--eval", action="store_true", help="also score the boxes against the dataset's GT (benchmark)")
    d.add_argument("--device", default="cpu")
    d.add_argument("--threads", type=int)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=run_detect)


def _range(text: str, flag: str) -> tuple[int, int]:
    try:
        lo, hi = (int(v) for v in text.split(","))
    except ValueError:
        raise DataError(f"{flag} {text!r}: expected MIN,MAX (two integers)") from None
    if not 0 <= lo <= hi:
        raise DataError(f"{flag} {text!r}: expected 0 <= MIN <= MAX")
    return lo, hi


def run_train_detector(args) -> int:
    from ...runinfo import set_threads
    from .run import train_detector

    obj_ids = parse_id_list(args.obj_ids, "--obj-ids")
    if not obj_ids:
        raise DataError("--obj-ids is empty")
    set_threads(args.threads)
    base = DetectorTrainConfig()
    scenes = replace(base.scenes, frames=args.scene_frames, objects_per_frame=args.objects_per_frame,
                     recipe=args.scene_recipe, cache_dir=args.scene_cache, backgrounds=args.backgrounds,
                     distractors=_range(args.distractors, "--distractors"))
    scenes = apply_scene_execution_arguments(scenes, args)
    try:
        w, h = (int(v) for v in args.input_size.lower().split("x"))
        model = replace(base.model, input_width=w, input_height=h)
    except ValueError as e:
        raise DataError(f"--input-size {args.input_size!r}: expected WxH, multiples of 16 ({e})") from None
    cfg = replace(base, obj_ids=obj_ids, scenes=scenes, model=model, iterations=args.iterations,
                  batch_size=args.batch_size,
                  lr=args.lr, device=args.device, threads=args.threads, seed=args.seed)
    ck = train_detector(cfg, BopDataset(args.dataset).root, args.out, args.train_dataset, args.train_split,
                        parse_id_list(args.train_scenes, "--train-scenes"), resume=not args.no_resume,
                        progress=not args.quiet)
    print(f"wrote {ck}")
    return 0


def run_detect(args) -> int:
    from pathlib import Path

    from ...data.detections import write_detections
    from ...eval.detections import detection_table, evaluate_detections
    from ...runinfo import set_threads, write_run_info
    from .infer import Detector, detect_dataset

    set_threads(args.threads)
    ds = BopDataset(args.dataset)
    det = Detector(args.checkpoint, args.device, DetectConfig(args.min_score, args.top_k, args.nms_iou))
    im_ids = parse_id_list(args.images, "--images")
    dets = detect_dataset(det, ds, args.scene_id, args.split, im_ids, progress=not args.quiet)
    path = write_detections(args.out, dets)
    write_run_info(Path(args.out).parent, "detect", vars(args) | {"func": None}, None)
    secs = [d.time for d in dets]
    print(f"wrote {path}: {len(dets)} detections" + (f", {np.median(secs):.3f} s per image (median)" if secs else ""))
    if args.eval:
        print(detection_table(evaluate_detections(dets, ds, args.split, args.scene_id, det.obj_ids, im_ids=im_ids)))
    return 0
