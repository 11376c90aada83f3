"""Where the pose estimator's rotation error comes from: the same instances, the same boxes, four inputs.

    python benchmarks/pose_gap.py CHECKPOINT --dataset DIR --scene-id N [--split test] [--obj-id 9]
                                  [--out runs/bench_pose_gap] [--max N]

For every ground-truth instance of the object in the scene (the jittered GT amodal boxes of every
benchmark, seed 0) the network sees:
  image        the crop of the photo or Blender render, as ``predict`` takes it;
  reshaded     that crop with the object's visible pixels replaced by its ray-cast Lambert rendering at
               the GT pose (occluders, background and crop path kept: only the object's shading changes);
  ray-cast     the object ray cast at the GT pose (training's renderer) over the image crop's own
               pixels, the occluders of the image kept on top (mask_visib): the object's shading and the
               occluders differ from the training crops only in where they come from;
  unoccluded   the ray-cast object alone over a photo background, as the training crops are.
The median rotation error (PnP) and ADD(-S) (PnP rotation, head translation where the model has the Patch-PnP
head, the silhouette fit where it has the amodal mask) of each, also
by visible fraction, separate the object's appearance, the occlusion and the pose distribution. Prints a
markdown table, writes OUT/gap.json and OUT/gap.png (the four inputs of a few instances side by side).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

BINS = [(0.0, 0.5), (0.5, 0.8), (0.8, 1.01)]


def visible_mask(ds, scene, im: int, k: int, hw: tuple[int, int], cache: dict) -> np.ndarray:
    """The scene's mask_visib PNG, or where it has none (LM-O as shipped here) the z-buffer of the annotated
    models at their GT poses (texpose.data.gt_masks; an unannotated occluder such as LM-O's benchvise is
    missed, so such an instance counts as visible there)."""
    p = scene.path / "mask_visib" / f"{im:06d}_{k:06d}.png"
    if p.is_file():
        return scene.mask(im, k, visib=True)
    if im not in cache:
        from texpose.data.gt_masks import compute_image_masks
        from texpose.geometry.mesh import load_mesh
        from texpose.geometry.raycast import MeshRaycaster

        casters = cache.setdefault("casters", {})
        gts = scene.gt[im]
        for g in gts:
            if g.obj_id not in casters:
                casters[g.obj_id] = MeshRaycaster(load_mesh(ds.model_path(g.obj_id)))
        cache[im] = [r.mask_visib for r in compute_image_masks(casters, [g.obj_id for g in gts],
                                                                [g.T_m2c for g in gts], scene.camera(im).cam_K, *hw)]
    return cache[im][k]


def instance_crops(ds, scene, obj, caster, S: int, pad_scale: float, max_n: int | None, seed: int = 0,
                   box=None, emission: tuple[float, float] = (0.0, 0.0)):
    """Banks (rgb, fg, K_crop, T_m2c) of the four inputs and the instances' visible fractions. ``caster`` draws the
    ray-cast object (the CAD model, or a textured model of the same shape); ``box`` is the CAD model's NOCS box
    (default: the caster's bounds); ``emission`` the share of its colour shown unlit (SynthConfig.emission)."""
    from texpose.pose.bank import CropBank
    from texpose.pose.crops import input_and_output_crops, jitter_bbox
    from texpose.pose.synth import SynthConfig, render_crop

    synth = SynthConfig(p_occluder=0.0, emission=emission)
    rng = np.random.default_rng(seed)
    recs = {k: [] for k in ("image", "reshaded", "ray-cast", "unoccluded")}
    visib, ids = [], []
    from texpose.pose.crops import NocsBox

    box = NocsBox.from_bounds(caster.mesh.bbox_min, caster.mesh.bbox_max) if box is None else box
    cache: dict = {}
    for im in sorted(scene.gt):
        gts, infos = scene.gt[im], scene.gt_info.get(im, [])
        rgb = None
        for k, (g, inf) in enumerate(zip(gts, infos)):
            if g.obj_id != obj.obj_id or inf.bbox_obj[2] <= 0 or inf.visib_fract <= 0:
                continue
            if max_n is not None and len(visib) >= max_n:
                break
            rgb = scene.rgb(im) if rgb is None else rgb
            cam_K = scene.camera(im).cam_K
            bb = jitter_bbox(inf.bbox_obj, np.random.default_rng([seed, scene.scene_id, im, k]), 0.1, 0.1)
            c_in, _ = input_and_output_crops(bb, S, pad_scale)
            img = c_in.warp(rgb, antialias=True)
            vis = c_in.warp(visible_mask(ds, scene, im, k, rgb.shape[:2], cache).astype(np.float32), antialias=True)
            r = render_crop(caster, g.T_m2c, cam_K, bb, S, box, rng, synth, obj.syms)
            obj_a = r["fg"].astype(np.float32) / 255.0            # the ray-cast object's coverage
            ray = r["rgb"].astype(np.float32)
            m = np.clip(np.minimum(obj_a, vis), 0, 1)[..., None]   # visible and covered by the ray-cast object
            reshaded = m * ray + (1 - m) * img
            # ray-cast object over the crop, then the image's occluders over it: where the render says the
            # object is there but not visible, something hides it, and its pixels come from the image
            hidden = np.clip(obj_a - vis, 0, 1)[..., None]
            a = obj_a[..., None]
            raycast = a * ray + (1 - a) * img
            raycast = hidden * img + (1 - hidden) * raycast
            full = np.full(obj_a.shape, 255, np.uint8)
            K = c_in.K(cam_K)
            for name, im_arr, fg in (("image", img, full), ("reshaded", reshaded, full), ("ray-cast", raycast, full),
                                     ("unoccluded", r["rgb"], r["fg"])):
                recs[name].append(dict(rgb=np.clip(np.asarray(im_arr) + 0.5, 0, 255).astype(np.uint8), fg=fg, K_crop=K,
                                       T_m2c=r["T_m2c"]))
            visib.append(float(inf.visib_fract))
            ids.append((im, k))
    if not visib:
        raise SystemExit(f"{scene.path}: no instance of object {obj.obj_id}")
    banks = {}
    s = S // 2
    for name, rs in recs.items():
        n = len(rs)
        banks[name] = CropBank(rgb=np.stack([x["rgb"] for x in rs]), fg=np.stack([x["fg"] for x in rs]),
                               mask_visib=np.zeros((n, s, s), bool), mask=np.zeros((n, s, s), bool),
                               xyz=np.zeros((n, s, s, 3), np.float32), K_crop=np.stack([x["K_crop"] for x in rs]),
                               T_m2c=np.stack([x["T_m2c"] for x in rs]), obj_index=np.zeros(n, np.int64))
    return banks, np.asarray(visib), ids


def figure(banks: dict, visib: np.ndarray, res: dict, path: Path, n: int = 8) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = np.linspace(0, len(visib) - 1, min(n, len(visib))).astype(int)
    names = list(banks)
    fig, axes = plt.subplots(len(names), len(idx), figsize=(1.4 * len(idx), 1.55 * len(names)), squeeze=False)
    for r, name in enumerate(names):
        b = banks[name]
        for c, i in enumerate(idx):
            ax = axes[r, c]
            img = b.rgb[i].astype(np.float32) / 255
            if name == "unoccluded":  # over mid grey: the benchmark composites a random photo
                a = b.fg[i].astype(np.float32)[..., None] / 255
                img = a * img + (1 - a) * 0.5
            ax.imshow(img)
            ax.set_xticks([]); ax.set_yticks([])
            ax.set_title(f"{res[name]['re_deg'][i]:.0f} deg" + (f", v {visib[i]:.2f}" if r == 0 else ""), fontsize=7)
            if c == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.suptitle("the same instances and boxes, four inputs; title: rotation error (v: visible fraction)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scene-id", type=int, default=2)
    ap.add_argument("--split", default="test")
    ap.add_argument("--obj-id", type=int, default=9)
    ap.add_argument("--max", type=int, default=None, help="at most this many instances")
    ap.add_argument("--textured-model", default=None,
                    help="draw the ray-cast inputs with this textured model of the object (e.g. a loop's baked PLY) "
                         "instead of the CAD colours: how far the learned look is from the photos, for the network")
    ap.add_argument("--emission", default="0,0", help="LO,HI: share of the colour shown unlit (a learned texture "
                                                       "holds the photos' light; 1,1 shows it as learned)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_pose_gap"))
    args = ap.parse_args(argv)
    emission = tuple(float(x) for x in args.emission.split(","))
    if len(emission) != 2 or not 0 <= emission[0] <= emission[1] <= 1:
        raise SystemExit(f"--emission {args.emission}: want LO,HI with 0 <= LO <= HI <= 1")

    from benchmarks.pose import sim_eval
    from texpose.data.bop import BopDataset
    from texpose.pose.predict import PosePredictor
    from texpose.pose.run import load_objects

    ds = BopDataset(Path(args.dataset))
    scene = ds.scene(args.scene_id, args.split)
    pred = PosePredictor(args.checkpoint, mode="auto")  # hybrid where the model has the Patch-PnP head
    if args.obj_id not in pred.index:
        raise SystemExit(f"{args.checkpoint}: no head for object {args.obj_id}")
    objs, casters = load_objects(ds, [args.obj_id])
    pts = casters[0].mesh.vertices.astype(np.float64)
    if len(pts) > 3000:
        pts = pts[np.random.default_rng(0).choice(len(pts), 3000, replace=False)]
    obj = pred.objects[args.obj_id]
    cfg = pred.model.cfg
    caster = casters[0]
    if args.textured_model:
        from texpose.data.io import DataError
        from texpose.geometry.mesh import MeshError
        from texpose.geometry.raycast import MeshRaycaster
        from texpose.pose.run import load_textured_model

        try:  # the training's own check: coloured, the CAD model's shape
            tex = load_textured_model(Path(args.textured_model), caster.mesh, args.obj_id, ds.model_path(args.obj_id))
        except (DataError, MeshError) as e:
            raise SystemExit(str(e))
        caster = MeshRaycaster(tex)
    banks, visib, ids = instance_crops(ds, scene, objs[0], caster, cfg.input_size, cfg.pad_scale, args.max,
                                       box=objs[0].nocs, emission=emission)
    res = {}
    for name, bank in banks.items():
        r = sim_eval(pred.model, bank, obj, pts, pred.mode, casters[0], pred.index[args.obj_id], per_crop=True)
        res[name] = r
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = ["all"] + [f"visible {a:.1f}-{min(b, 1):.1f}" for a, b in BINS]
    extra = ["depth error (head / fit)"]
    lines = [f"**{Path(args.dataset).name} scene {args.scene_id}, object {args.obj_id}: median rotation error (deg) / "
             f"ADD(-S) (%) with the silhouette fit, {len(visib)} instances**", "",
             "| input | " + " | ".join(cols + extra) + " |", "|---|" + "---|" * (len(cols) + 1)]
    table = {}
    for name, r in res.items():
        fit = r.get("silhouette", r)  # a model without the amodal mask: its own translation
        re, ok = np.asarray(r["re_deg"]), np.asarray(fit["add_s_ok"])
        cells, row = [], {}
        for c, (a, b) in zip(cols, [(0.0, 2.0)] + BINS):
            sel = (visib >= a) & (visib < b)
            row[c] = {"n": int(sel.sum()), "median_re_deg": float(np.median(re[sel])) if sel.any() else None,
                      "add_s": float(ok[sel].mean()) if sel.any() else None}
            cells.append(f"{row[c]['median_re_deg']:.1f} / {100 * row[c]['add_s']:.0f} (n {row[c]['n']})"
                         if sel.any() else "-")
        row["median_depth_error"] = {"head": r["median_depth_error"], "fit": fit["median_depth_error"]}
        cells.append(f"{100 * r['median_depth_error']:.1f} / {100 * fit['median_depth_error']:.1f} %")
        table[name] = row
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    (out / "gap.json").write_text(json.dumps({"checkpoint": str(Path(args.checkpoint).resolve()),
                                              "dataset": str(Path(args.dataset).resolve()),
                                              "scene_id": args.scene_id, "obj_id": args.obj_id, "table": table,
                                              "textured_model": args.textured_model, "emission": list(emission),
                                              "instances": [list(i) for i in ids], "visib_fract": visib.tolist(),
                                              "re_deg": {k: v["re_deg"] for k, v in res.items()}}, indent=1))
    figure(banks, visib, res, out / "gap.png")
    print(f"{out / 'gap.json'}, {out / 'gap.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
