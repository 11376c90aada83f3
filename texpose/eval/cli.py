"""`texpose eval` and `texpose overlay`."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..config import hidden_alias
from ..data.bop import BopDataset
from ..data.io import DataError, parse_id_list, write_image, write_json


def add_eval_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="ADD(-S), proj-2D, 5cm5deg and AUC of a BOP results CSV",
                       description="Evaluate pose estimates against a BOP dataset's ground truth. "
                                   "Missing estimates count as failures. Estimates that cannot be scored (an "
                                   "unknown object, an image without ground truth, an object its image does not "
                                   "show) are named in a warning; a file of only those is an error.")
    p.add_argument("--dataset", required=True, help="BOP dataset root (models/, models_eval/, SPLIT/SCENE/)")
    p.add_argument("--results", required=True, help="BOP results CSV (scene_id,im_id,obj_id,score,R,t,time)")
    p.add_argument("--split", default="test")
    p.add_argument("--scene-id", type=int, action="append", help="scene id (repeatable); default: those in the CSV")
    hidden_alias(p, "--scene", "--scene-id", type=int, action="append")
    p.add_argument("--images", help="image ids to evaluate: '3,8,17' or @FILE (a file of ids); default: all with GT")
    p.add_argument("--obj-ids", help="objects to evaluate; default: those in the CSV")
    p.add_argument("--symmetric", help="ids of symmetric objects (ADD-S), e.g. 10,11; default: models_info symmetries")
    p.add_argument("--bop19", action="store_true",
                   help="also the BOP'19 scores: AR of VSD (scenes with depth), MSSD and MSPD on the BOP'19 targets, "
                        "and a check that the results file would be accepted by the BOP submission system")
    p.add_argument("--out", help="write metrics JSON here")
    p.add_argument("--curves", help="write a PNG of the ADD(-S) recall curves here")
    p.set_defaults(func=run_eval)

    e = sub.add_parser("eval-detections", help="AP, AP50 and recall@0.5 of 2D detections (COCO / BOP style)",
                       description="Score a detections JSON (BOP/COCO results: scene_id, image_id, category_id, "
                                   "bbox [x, y, w, h], score) against the amodal GT boxes: AP over IoU 0.5:0.95, "
                                   "AP50, AP75 and recall at IoU 0.5 per object, on the BOP'19 targets when the "
                                   "dataset has test_targets_bop19.json; instances with visib_fract < 0.1 ignored.")
    e.add_argument("--dataset", required=True)
    e.add_argument("--detections", required=True, help="detections JSON (e.g. of texpose detect)")
    e.add_argument("--split", default="test")
    e.add_argument("--scene-id", type=int, action="append", help="scene id (repeatable); default: those detected")
    e.add_argument("--images", help="image ids ('3,8,17' or @FILE); default: every target image (an image "
                                    "without a detection of its object counts as missed)")
    e.add_argument("--obj-ids", help="objects; default: all with GT in the evaluated images")
    e.add_argument("--min-visib", type=float, default=0.1, help="GT instances less visible are ignored")
    e.add_argument("--out", help="write metrics JSON here")
    e.set_defaults(func=run_eval_detections)

    o = sub.add_parser("overlay", help="PNG overlays of estimated (red) and GT (green) model outlines")
    o.add_argument("--dataset", required=True)
    o.add_argument("--results", required=True, help="BOP results CSV")
    o.add_argument("--split", default="test")
    o.add_argument("--scene-id", type=int, help="scene id (required)")
    hidden_alias(o, "--scene", "--scene-id", type=int)
    o.add_argument("--images", help="image ids ('3,8' or @FILE, a file of them); default: the first 6 in the CSV")
    o.add_argument("--obj-ids", help="objects to draw; default: all in the CSV")
    o.add_argument("--out", required=True, help="output folder (one PNG per image plus overlay_grid.png)")
    o.add_argument("--no-gt", action="store_true", help="draw only the estimates")
    o.set_defaults(func=run_overlay)


def run_eval_detections(args) -> int:
    from ..data.detections import read_detections
    from ..runinfo import versions
    from .detections import detection_table, evaluate_detections

    ds = BopDataset(args.dataset)
    ev = evaluate_detections(read_detections(args.detections), ds, args.split, args.scene_id,
                             parse_id_list(args.obj_ids, "--obj-ids"), args.min_visib,
                             parse_id_list(args.images, "--images"), source=str(args.detections))
    print(detection_table(ev))
    if args.out:
        write_json(args.out, {**ev, "detections": str(args.detections), "dataset": str(args.dataset),
                              "versions": versions()})
        print(f"wrote {args.out}")
    return 0


def run_eval(args) -> int:
    """``texpose eval``: the config of the command line through :func:`~texpose.eval.api.evaluate_results`, the
    function the Python API calls ``texpose.evaluate_results``."""
    from . import api
    from .evaluate import EvalConfig

    cfg = EvalConfig(split=args.split, scene_ids=args.scene_id, im_ids=parse_id_list(args.images, "--images"),
                     obj_ids=parse_id_list(args.obj_ids, "--obj-ids"),
                     symmetric=parse_id_list(args.symmetric, "--symmetric"), bop19=args.bop19)
    res = api.evaluate_results(args.dataset, args.results, cfg, out=args.out, curves=args.curves)
    print(res.table())
    check = res.metrics.get("results_check")
    if check is not None:
        for p in check["problems"]:
            print(f"warning: {p}")
        if check["bop19_accepted"]:
            print(f"{args.results}: a valid BOP'19 results file")
    for path in (args.out, args.curves):
        if path:
            print(f"wrote {path}")
    return 0


def run_overlay(args) -> int:
    from ..data.results import read_results
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster
    from .overlay import GREEN, RED, pose_overlay, tile

    if args.scene_id is None:
        raise DataError("texpose overlay: --scene-id is required")
    ds = BopDataset(args.dataset)
    scene = ds.scene(args.scene_id, args.split)
    ests = [e for e in read_results(args.results) if e.scene_id == args.scene_id]
    objs = parse_id_list(args.obj_ids, "--obj-ids")
    if objs is not None:
        ests = [e for e in ests if e.obj_id in objs]
    ims = parse_id_list(args.images, "--images") or sorted({e.im_id for e in ests})[:6]
    if not ims:
        raise DataError(f"{args.results}: no estimates for scene {args.scene_id}")
    casters: dict[int, MeshRaycaster] = {}

    def caster(oid):
        if oid not in casters:
            casters[oid] = MeshRaycaster(load_mesh(ds.model_path(oid)))
        return casters[oid]

    out = Path(args.out)
    tiles = []
    for im in ims:
        items = []
        mine = [e for e in ests if e.im_id == im]
        if not args.no_gt:
            items += [(caster(g.obj_id), g.T_m2c, GREEN) for g in scene.gt.get(im, [])
                      if any(e.obj_id == g.obj_id for e in mine) or not mine]
        items += [(caster(e.obj_id), e.T_m2c, RED) for e in mine]
        img = pose_overlay(scene.rgb(im), scene.camera(im).cam_K, items)
        write_image(out / f"{im:06d}.png", img)
        tiles.append(img)
    write_image(out / "overlay_grid.png", tile(tiles, cols=min(3, len(tiles))))
    print(f"wrote {len(tiles)} overlays to {out}")
    return 0
