"""What the loop's fine-tuning trains on beside what it is tested on: test photos of LM-O and ray-cast crops of
the CAD colours and of the learned textures at the same GT poses.

    python benchmarks/selfsup_crops_figure.py --run runs/bench_selfsup/cpu --obj-ids 9 [--rows 4]
                                              [--out docs/figures/selfsup_crops_obj09.png]

RUN: benchmarks/selfsup.py's OUT/PRESET. Columns: the test photo cropped as `predict` crops it (GT box); the
ray-cast training crop of the CAD model at the GT pose (the recipe's light from the camera's side, no highlight,
no occluder); the same of the texture (b) baked from its labels, and (c) from the GT poses, where they exist,
a share of them shown unlit as the loop's fine-tuning does (--emission).
Only the figure reads GT poses; nothing is trained.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="benchmarks/selfsup.py's OUT/PRESET folder")
    ap.add_argument("--obj-ids", default="9")
    ap.add_argument("--rows", type=int, default=4, help="test photos per object (most visible first, spread)")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--emission", default=None, metavar="LO,HI",
                    help="share of a learned texture shown unlit (default: the loop's finetune.textured_emission; "
                         "0,0: lit as the CAD colours are)")
    ap.add_argument("--dataset", default=str(LMO))
    ap.add_argument("--out", default=None, help="PNG (default RUN/crops_obj_KK.png)")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from texpose.data.bop import BopDataset
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.pose.crops import input_and_output_crops
    from texpose.pose.run import load_objects, synth_config_for
    from texpose.pose.synth import render_crop

    sys.path.insert(0, str(REPO / "benchmarks"))
    from selfsup import split_images  # the benchmark's own split: these are its test photos

    from dataclasses import replace

    from texpose.pipeline.config import FinetuneConfig

    em = tuple(float(x) for x in args.emission.split(",")) if args.emission else FinetuneConfig().textured_emission
    ds, run = BopDataset(args.dataset), Path(args.run)
    scene = ds.scene(2)
    cfg = synth_config_for(ds, p_occluder=0.0, views="upper")
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    rows, titles = [], ["LM-O test photo (GT box)", "CAD colours"]
    for ob, cad in zip(*load_objects(ds, obj_ids)):
        oid = ob.obj_id
        casters = {"CAD colours": cad}
        for m, name in (("texpose", "(b) learned from its labels"), ("gt", "(c) learned from GT poses")):
            p = run / f"obj_{oid:06d}" / m / "loop1" / "texture" / f"obj_{oid:06d}" / f"obj_{oid:06d}.ply"
            if p.is_file():
                casters[name] = MeshRaycaster(load_mesh(p))
                titles += [name] if name not in titles else []
        _, test = split_images(ds, 2, oid)
        inst = sorted(((inf.visib_fract, im, k) for im in test for k, (g, inf) in
                       enumerate(zip(scene.gt[im], scene.gt_info[im])) if g.obj_id == oid), reverse=True)
        for _, im, k in inst[:: max(len(inst) // args.rows, 1)][: args.rows]:
            g, inf = scene.gt[im][k], scene.gt_info[im][k]
            K = scene.camera(im).cam_K
            c_in, _ = input_and_output_crops(inf.bbox_obj, args.size, cfg.pad_scale)
            imgs = [c_in.warp(scene.rgb(im), antialias=True)]
            for name, c in casters.items():  # the same light for every look (the same generator seed)
                look = cfg if name == "CAD colours" else replace(cfg, emission=em)
                rec = render_crop(c, g.T_m2c, K, inf.bbox_obj, args.size, ob.nocs, np.random.default_rng([oid, im]),
                                  look)
                fg = rec["fg"][..., None].astype(np.float64) / 255
                imgs.append((rec["rgb"] * fg + 255 * (1 - fg)).astype(np.uint8))  # on white
            rows.append((f"obj {oid} / im {im}", imgs))
    n = max(len(r[1]) for r in rows)
    fig, axes = plt.subplots(len(rows), n, figsize=(1.6 * n, 1.65 * len(rows)), dpi=110, squeeze=False)
    for r, (name, imgs) in enumerate(rows):
        for c in range(n):
            ax = axes[r, c]
            ax.set_xticks([]), ax.set_yticks([])
            if c < len(imgs):
                ax.imshow(imgs[c], interpolation="nearest")
            if r == 0 and c < len(titles):
                ax.set_title(titles[c], fontsize=7)
            if c == 0:
                ax.set_ylabel(name, fontsize=7)
    fig.tight_layout()
    out = Path(args.out or run / f"crops_obj_{'_'.join(f'{o:02d}' for o in obj_ids)}.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
