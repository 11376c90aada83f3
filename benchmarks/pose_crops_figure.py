"""Training crops beside real crops of the same objects at the same poses (issue 38's figure).

    python benchmarks/pose_crops_figure.py [--obj-ids 1,5,8,9] [--per-object 3] [--out docs/figures/pose_crops_vs_real.png]

Rows: LM-O scene 2 instances (the GT pose and box, most visible first). Columns: the photo cropped through
`predict`'s path (prefiltered); the ray-cast crop at the same pose as the recipe before issue 38 made it
(light on the wrong side of the surface: ambient only; one ray per pixel); as it is now (lit from the
camera's side, 2 x 2 rays per pixel); the same after the training augmentation (photo background,
GDR-Net-strength colour, dropout, blur, noise). Only the figure uses GT poses: nothing is trained.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def old_crop(caster, T, K, bbox, S, box, rng, cfg):
    """The crop as the code before issue 38 shaded it: -(n . l) with l on the camera side is <= 0 on
    every camera-facing surface, so only its random ambient factor remained; one ray per pixel."""
    import numpy as np

    from texpose.pose.synth import render_crop

    rec = render_crop(caster, T, K, bbox, S, box, rng, replace(cfg, supersample=1, ambient=(1.0, 1.0)))
    amb = rng.uniform(*cfg.ambient)  # the unlit colour times the ambient term alone
    rec["rgb"] = (rec["rgb"].astype(np.float64) * amb + 0.5).astype(np.uint8)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-ids", default="1,5,8,9")
    ap.add_argument("--per-object", type=int, default=2)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--out", default=str(REPO / "docs" / "figures" / "pose_crops_vs_real.png"))
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from texpose.data.bop import BopDataset
    from texpose.pose.augment import Augmenter
    from texpose.pose.config import strong_augment
    from texpose.pose.crops import input_and_output_crops
    from texpose.pose.run import load_objects, synth_config_for
    from texpose.pose.synth import render_crop

    ds = BopDataset(LMO)
    scene = ds.scene(2)
    obj_ids = [int(x) for x in args.obj_ids.split(",")]
    objs, casters = load_objects(ds, obj_ids)
    cfg = synth_config_for(ds, p_occluder=0.0)
    aug = Augmenter(strong_augment())
    gen = torch.Generator().manual_seed(0)
    rows = []
    for ob, caster in zip(objs, casters):
        inst = [(inf.visib_fract, im, k) for im in sorted(scene.gt) for k, (g, inf) in
                enumerate(zip(scene.gt[im], scene.gt_info[im])) if g.obj_id == ob.obj_id]
        for _, im, k in sorted(inst, reverse=True)[: args.per_object * 7: 7]:
            g, inf = scene.gt[im][k], scene.gt_info[im][k]
            K = scene.camera(im).cam_K
            c_in, _ = input_and_output_crops(inf.bbox_obj, args.size, cfg.pad_scale)
            real = c_in.warp(scene.rgb(im), antialias=True)
            rng = np.random.default_rng([ob.obj_id, im])
            old = old_crop(caster, g.T_m2c, K, inf.bbox_obj, args.size, ob.nocs, rng, cfg)
            new = render_crop(caster, g.T_m2c, K, inf.bbox_obj, args.size, ob.nocs, np.random.default_rng([ob.obj_id, im]),
                              cfg)
            x = torch.from_numpy(new["rgb"]).permute(2, 0, 1)[None].float() / 255
            fg = torch.from_numpy(new["fg"])[None].float() / 255
            a = (aug(x, fg, gen)[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
            rows.append((f"{ob.obj_id} / im {im}", real, old["rgb"], new["rgb"], a))
    titles = ["LM-O photo (GT box)", "before: unlit, 1 ray/px", "now: lit, 2x2 rays/px", "now, augmented"]
    fig, axes = plt.subplots(len(rows), 4, figsize=(6.4, 1.65 * len(rows)), dpi=110)
    for r, (name, *imgs) in enumerate(rows):
        for c, img in enumerate(imgs):
            ax = axes[r, c]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(titles[c], fontsize=7)
            if c == 0:
                ax.set_ylabel(name, fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
