"""`texpose gt-masks`: masks, visible masks and scene_gt_info for a BOP scene."""
from __future__ import annotations

import argparse


def add_gt_masks_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gt-masks", help="compute mask/, mask_visib/ and scene_gt_info.json by ray casting",
                       description="Ray cast the models at the GT poses of a BOP scene (z-buffering the "
                                   "annotated objects) and write mask/, mask_visib/ and scene_gt_info.json.")
    p.add_argument("--dataset", required=True)
    p.add_argument("--scene-id", type=int, help="scene id (required)")
    p.add_argument("--scene", dest="scene_id", type=int, help=argparse.SUPPRESS)  # the earlier spelling
    p.add_argument("--split", default="test")
    p.add_argument("--out", help="output scene folder (default: the scene folder itself)")
    p.add_argument("--images", help="image ids ('3,8' or @FILE, a file of them); default: all")
    p.set_defaults(func=run_gt_masks)


def run_gt_masks(args) -> int:
    from .bop import BopDataset
    from .gt_masks import compute_scene_masks
    from .io import DataError, parse_id_list

    if args.scene_id is None:
        raise DataError("texpose gt-masks: --scene-id is required")
    ds = BopDataset(args.dataset)
    scene = ds.scene(args.scene_id, args.split)
    infos = compute_scene_masks(ds, scene, args.out, im_ids=parse_id_list(args.images, "--images"))
    print(f"wrote masks of {sum(len(v) for v in infos.values())} instances in {len(infos)} images "
          f"to {args.out or scene.path}")
    return 0
