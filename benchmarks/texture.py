"""Texture benchmark on LM-O (../shared/data/lmo): learned texture vs references.

Per object: the images showing it are split (even positions -> train, odd -> test).
Training gets poses perturbed from GT (rot 5 deg, lateral 5 mm, depth 2 %, fixed seed)
and visible masks z-buffered at those noisy poses (all annotated objects perturbed).
Evaluation renders the static texture at the GT poses of the test images (128 x 128
crops of 1.5 x the GT box) and measures PSNR / SSIM over visible pixels (z-buffer of
the annotated models at GT, eroded 1 px), keeping only test images whose BOP
visib_fract (from real depth, sees the unannotated benchvise) is not below the
z-buffer's by more than 0.05. Runs: the learner at the noisy poses without and with per-view pose
refinement (`--refine-poses`: the training-pose errors against GT before and after, dropped views,
the wall-time ratio); the refined field is the one baked (without --no-refine-run). References measured in the same run: CAD vertex colours,
mean colour, naive multi-view per-vertex colour average (noisy and GT poses), the learner
trained with GT poses + GT masks, and a test-fit oracle: the per-vertex average of the
test photos themselves at their GT poses, the best static vertex colours for this
evaluation (it reads test data: a bound, not a method). Optional ablation (E_adv / E_reg on/off).

    python benchmarks/texture.py --objects 9 --iters 400 --pretrain-iters 400 --ablation
    python benchmarks/texture.py --objects 9,5,12 --masks photo       # masks that do not move with the pose
    python benchmarks/texture.py --objects 9 --masks predicted --pose-checkpoint CK
    python benchmarks/texture.py --objects 9 --masks predicted --poses predicted --pose-checkpoint CK  # the loop's

``--masks``: the training views' visible masks. pose (the default): z-buffered at the noisy poses, so they
follow a refined pose (an occluder's pixels inside the moved silhouette then pull it); photo: z-buffered at
the GT poses, the stand-in for an estimator's visible masks (labelled so in the output: they read GT); the
refinement's silhouette term and guard act on those; predicted: the visible masks that ``predict`` of a pose
checkpoint gives on the training photos (jittered GT boxes, seed 0), where it found the object (other views
fall back to photo masks, counted in the output). ``--poses predicted``: the training views start from that
checkpoint's poses instead of the perturbed GT (photos without a prediction are left out), so that with
``--masks predicted`` the runs learn from what the loop's texture stage gets.

GT poses are read here (evaluation code) and never by texpose.texture training code.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from texpose.data.bop import BopDataset  # noqa: E402
from texpose.data.gt_masks import bbox_from_mask, compute_image_masks  # noqa: E402
from texpose.data.io import write_image, write_json  # noqa: E402
from texpose.geometry.camera import crop_from_bbox  # noqa: E402
from texpose.geometry.mesh import Mesh, load_mesh  # noqa: E402
from texpose.geometry.raycast import MeshRaycaster  # noqa: E402
from texpose.geometry.rotations import perturb_pose, project_to_so3, rotation_error_deg  # noqa: E402
from texpose.texture.data import TextureDataset  # noqa: E402
from texpose.texture.field import FieldConfig  # noqa: E402
from texpose.texture.renders import image_grid, render_view  # noqa: E402
from texpose.texture.config import RefineConfig  # noqa: E402
from texpose.texture.trainer import (PretrainConfig, TextureConfig, TextureTrainer,  # noqa: E402
                                     pretrain_geometry)

LMO = ROOT / ".." / "shared" / "data" / "lmo"


def psnr_ssim(pred: np.ndarray, real: np.ndarray, vis: np.ndarray) -> tuple[float, float]:
    """PSNR / SSIM (11x11 Gaussian, kornia) over visible pixels; invisible ones copied from real."""
    import kornia

    se = ((pred - real) ** 2)[vis].mean()
    psnr = float(-10 * np.log10(max(se, 1e-10)))
    p = np.where(vis[..., None], pred, real)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None].float()  # noqa: E731
    ssim_map = kornia.metrics.ssim(t(p), t(real), 11).mean(1)[0].numpy()
    return psnr, float(ssim_map[vis].mean())


def naive_vertex_average(mesh: Mesh, caster: MeshRaycaster, views: list[dict]) -> Mesh:
    """The naive multi-view baseline: average the pixel colours each vertex sees (z-buffer visibility,
    inside the visible mask) over the training photos at their (noisy) poses. A learned texture that
    does not beat this simple projection is not worth its cost, hence its place in the benchmark."""
    acc = np.zeros((len(mesh.vertices), 3))
    cnt = np.zeros(len(mesh.vertices))
    for v in views:
        T, K, img, vis = v["T"], v["K"], v["img"], v["mask"]
        H, W = vis.shape
        gb = caster.render(T, K, H, W, with_color=False)
        pc = mesh.vertices @ T[:3, :3].T + T[:3, 3]
        uv = pc @ K.T
        uv = uv[:, :2] / uv[:, 2:3]
        u, w = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok = (u >= 0) & (u < W) & (w >= 0) & (w < H)
        idx = np.nonzero(ok)[0]
        ok2 = vis[w[idx], u[idx]] & (np.abs(gb.depth[w[idx], u[idx]] - pc[idx, 2]) < 3.0)
        idx = idx[ok2]
        acc[idx] += img[w[idx], u[idx]].astype(np.float64) / 255.0
        cnt[idx] += 1
    col = mesh.vertex_colors.astype(np.float64).copy() if mesh.vertex_colors is not None else np.full(
        (len(mesh.vertices), 3), 0.5)
    seen = cnt > 0
    col[seen] = acc[seen] / cnt[seen, None]
    return Mesh(mesh.vertices, mesh.faces, mesh.vertex_normals, col.astype(np.float32))


def bake_and_check(tr: TextureTrainer, mesh: Mesh, obj: int, out: Path, evaluate, cad_render,
                   resolution: int) -> dict:
    """Bake the learned field (xatlas atlas, normal view directions, mean lighting code),
    score the baked mesh at the held-out GT poses like the field, and render the exported
    OBJ in Blender at a training pose against the field's own volume render there."""
    from benchmarks.bake import blender_render
    from texpose.bake import BakeConfig, NormalViewQuery, TrainingView, bake_field, coverage_from_views
    from texpose.texture.renders import field_radiance

    ds, fld = tr.ds, tr.field.eval()
    views = [TrainingView(v.T_m2c, v.K_crop, ds.crop_size, ds.crop_size, v.mask) for v in ds.views]
    t0 = time.perf_counter()
    res = bake_field(mesh, NormalViewQuery(field_radiance(fld)), BakeConfig(resolution=resolution),
                     out, obj, coverage=coverage_from_views(mesh, views), views=views)
    r = {"resolution": resolution, "bake_seconds": time.perf_counter() - t0}
    r.update(evaluate(cad_render(load_mesh(out / f"obj_{obj:06d}.obj"))))
    # Blender at a training pose (its crop, 128 x 128) vs the field's volume render
    v = ds.views[0]
    S = ds.crop_size
    img = blender_render(out / f"obj_{obj:06d}.obj", v.T_m2c, v.K_crop, S, S)
    fr = render_view(fld, ds.caster, v.T_m2c, v.cam_K, 0, 0, crop=v.crop)
    inner = cv2.erode(fr.cad_hit.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & (img[..., 3] > 250)
    se = float(np.mean((img[..., :3][inner] / 255.0 - fr.rgb[inner]) ** 2))
    r["blender_vs_field_psnr"] = float(-10 * np.log10(max(se, 1e-12)))
    write_image(out / "blender_vs_field.png", image_grid([[img[..., :3].astype(np.float32) / 255.0, fr.rgb]]))
    return r


def predictions(checkpoint: str, ds: BopDataset, obj: int, im_ids: list[int],
                out: Path) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """({im_id: (H, W) bool visible mask}, {im_id: (4, 4) T_m2c}) that ``predict`` gives for the object
    where it found a pose (the jittered GT boxes of every benchmark, seed 0; the best-scoring one per image):
    what the loop's texture stage learns from."""
    from texpose.data.io import read_mask
    from texpose.data.results import read_results
    from texpose.pose.predict import predict_dataset, read_mask_index

    csv = predict_dataset(checkpoint, ds, [2], out, obj_ids=[obj], im_ids=im_ids, progress=False, mode="auto")
    found = sorted(Path(out).rglob("mask_visib_index.json"))
    index = read_mask_index(found[0]) if found else {}
    masks = {im: read_mask(paths[0]).astype(bool) for (im, o), paths in index.items() if o == obj and paths}
    poses: dict[int, tuple[float, np.ndarray]] = {}
    for e in read_results(csv):
        if e.obj_id == obj and (e.im_id not in poses or e.score > poses[e.im_id][0]):
            poses[e.im_id] = (e.score, e.T_m2c)
    return masks, {im: T for im, (_, T) in poses.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="9,5,12")
    ap.add_argument("--iters", type=int, default=600)
    ap.add_argument("--pretrain-iters", type=int, default=500)
    ap.add_argument("--crop", type=int, default=128)
    ap.add_argument("--batch-images", type=int, default=8)
    ap.add_argument("--geo-width", type=int, default=128)
    ap.add_argument("--geo-depth", type=int, default=8)
    ap.add_argument("--head-width", type=int, default=128)
    ap.add_argument("--lr", type=float, default=TextureConfig.lr)
    ap.add_argument("--lambda-transient", type=float, default=TextureConfig.lambda_transient)
    ap.add_argument("--texture-encoding", default=TextureConfig.texture_encoding,
                    choices=["pe", "hashgrid", "pe+hashgrid"])
    ap.add_argument("--static-pe-freqs", type=int, default=TextureConfig.static_pe_freqs)
    ap.add_argument("--view-dirs", action=argparse.BooleanOptionalAction, default=TextureConfig.static_view_dirs,
                    help="static head sees the view direction (the paper); --no-view-dirs: view independent")
    ap.add_argument("--static-colour", choices=("volume", "surface"), default=TextureConfig.static_colour)
    ap.add_argument("--grid-cell-px", type=float, default=TextureConfig.grid_cell_px)
    ap.add_argument("--no-bake", action="store_true", help="skip baking the noisy-pose field (refined unless "
                                                          "--no-refine-run)")
    ap.add_argument("--bake-resolution", type=int, default=1024)
    ap.add_argument("--ablation", action="store_true", help="also E_adv/E_reg on/off with noisy poses")
    ap.add_argument("--no-gt-run", action="store_true", help="skip the GT-pose upper bound")
    ap.add_argument("--no-refine-run", action="store_true", help="skip the run with pose refinement")
    ap.add_argument("--references-only", action="store_true",
                    help="only the references (CAD, mean, naive average, test-fit oracle): no training")
    ap.add_argument("--eval-every", type=int, default=0, help="evaluate the noisy run during training")
    ap.add_argument("--max-test", type=int, default=0, help="cap on test images (0 = all)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "runs" / "bench_texture"))
    ap.add_argument("--figures", default=None, help="write a comparison grid PNG here per object")
    ap.add_argument("--masks", choices=("pose", "photo", "predicted"), default="pose",
                    help="the training masks: z-buffered at the noisy poses (pose), at GT (photo, the stand-in for "
                         "an estimator's), or predicted by --pose-checkpoint")
    ap.add_argument("--poses", choices=("noisy", "predicted"), default="noisy",
                    help="the training views' initial poses: GT perturbed by 5 deg / 5 mm / 2 %% (noisy), or "
                         "predicted by --pose-checkpoint (the loop's texture stage; photos without a prediction "
                         "are left out)")
    ap.add_argument("--pose-checkpoint", default=None, help="the pose model of --masks / --poses predicted")
    args = ap.parse_args(argv)
    if "predicted" in (args.masks, args.poses) and not args.pose_checkpoint:
        ap.error("--masks predicted and --poses predicted need --pose-checkpoint")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    out = Path(args.out)
    ds = BopDataset(LMO)
    scene = ds.scene(2, "test")
    H, W = ds.camera.height, ds.camera.width
    casters = {o: MeshRaycaster(load_mesh(ds.model_path(o))) for o in sorted(ds.models_info)}
    report = {"args": vars(args), "objects": {}}
    for obj in [int(x) for x in args.objects.split(",")]:
        t_obj = time.perf_counter()
        rng = np.random.default_rng(args.seed + obj)
        mesh, caster = casters[obj].mesh, casters[obj]
        ids = [im for im in scene.image_ids if any(g.obj_id == obj for g in scene.gt[im])]
        train_ids, test_ids = ids[0::2], ids[1::2]
        # ---- training inputs: noisy poses and z-buffered masks at those poses
        inputs = {"noisy": {}, "gt": {}}
        predicted, pred_poses, n_predicted = {}, {}, 0
        if "predicted" in (args.masks, args.poses):
            predicted, pred_poses = predictions(args.pose_checkpoint, ds, obj, train_ids, out / f"obj{obj}" / "predict")
            if args.poses == "predicted":
                train_ids = [im for im in train_ids if im in pred_poses]
            print(f"obj {obj}: predicted poses on {len(pred_poses)}, masks on {len(predicted)} training photos",
                  flush=True)
        for im in train_ids:
            gts = scene.gt[im]
            K = scene.camera(im).cam_K
            T_gt = [g.T_m2c for g in gts]
            T_no = [perturb_pose(T, rng, 5.0, 5.0, 0.02) for T in T_gt]
            k = [g.obj_id for g in gts].index(obj)
            if args.poses == "predicted":  # the "noisy" runs start from the estimator's pose
                T_no[k] = pred_poses[im]
            for key, Ts in (("noisy", T_no), ("gt", T_gt)):
                m = compute_image_masks(casters, [g.obj_id for g in gts], Ts, K, H, W)[k].mask_visib
                inputs[key][im] = (Ts[k], m)
        rgb = {im: scene.rgb(im) for im in train_ids}
        # the masks the runs at noisy poses train with
        mask_src = {"pose": "noisy"}.get(args.masks, "gt")
        train_masks = {im: inputs[mask_src][im][1] for im in train_ids}
        if args.masks == "predicted":
            n_predicted = len(set(predicted) & set(train_ids))
            train_masks.update({im: m for im, m in predicted.items() if im in train_masks})
            print(f"obj {obj}: predicted masks on {n_predicted}/{len(train_ids)} training photos", flush=True)
        # ---- evaluation targets at GT poses
        tests = []
        for im in test_ids:
            gts = scene.gt[im]
            k = [g.obj_id for g in gts].index(obj)
            K = scene.camera(im).cam_K
            res = compute_image_masks(casters, [g.obj_id for g in gts], [g.T_m2c for g in gts], K, H, W)[k]
            bop_vf = scene.gt_info[im][k].visib_fract if scene.gt_info else 1.0
            if res.info.px_count_visib < 200 or bop_vf < res.info.visib_fract - 0.05:
                continue  # an unmodelled occluder (benchvise) hides part of the object
            T = gts[k].T_m2c
            crop = crop_from_bbox(bbox_from_mask(res.mask), args.crop)
            real = crop.warp(scene.rgb(im)).astype(np.float32) / 255.0
            vis = cv2.erode(crop.warp(res.mask_visib.astype(np.uint8), cv2.INTER_NEAREST),
                            np.ones((3, 3), np.uint8)).astype(bool)
            tests.append({"im": im, "T": T, "K": K, "crop": crop, "real": real, "vis": vis,
                          "mask_full": res.mask_visib})
        if args.max_test:
            tests = tests[:args.max_test]
        print(f"obj {obj}: {len(train_ids)} train, {len(tests)}/{len(test_ids)} test images kept", flush=True)

        def evaluate(render_fn) -> dict:
            ps, ss = [], []
            for t in tests:
                p = render_fn(t)
                a, b = psnr_ssim(p, t["real"], t["vis"])
                ps.append(a)
                ss.append(b)
            return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss))}

        def cad_render(m: Mesh):
            c = MeshRaycaster(m)
            return lambda t: c.render(t["T"], t["crop"].K(t["K"]), args.crop, args.crop).color

        res_obj: dict = {"n_train": len(train_ids), "n_test": len(tests), "masks": args.masks, "poses": args.poses,
                         **({"n_predicted_masks": n_predicted} if args.masks == "predicted" else {})}
        res_obj["cad_colours"] = evaluate(cad_render(mesh))
        # mean colour of the training images' masked pixels (noisy masks)
        mc = np.concatenate([rgb[im][inputs["noisy"][im][1]] for im in train_ids]).mean(0) / 255.0
        res_obj["mean_colour"] = evaluate(lambda t: np.broadcast_to(mc, t["real"].shape).astype(np.float32))
        navg = naive_vertex_average(mesh, caster, [{"T": inputs["noisy"][im][0], "K": scene.camera(im).cam_K,
                                                    "img": rgb[im], "mask": inputs["noisy"][im][1]}
                                                   for im in train_ids])
        res_obj["naive_vertex_average_noisy"] = evaluate(cad_render(navg))
        navg_gt = naive_vertex_average(mesh, caster, [{"T": inputs["gt"][im][0], "K": scene.camera(im).cam_K,
                                                       "img": rgb[im], "mask": inputs["gt"][im][1]}
                                                      for im in train_ids])
        res_obj["naive_vertex_average_gt"] = evaluate(cad_render(navg_gt))
        # oracle: per-vertex means of the TEST photos at their GT poses. The per-vertex mean is the
        # MSE-optimal static colour, so this bounds what any static vertex texture can score here.
        oracle = naive_vertex_average(mesh, caster, [{"T": t["T"], "K": t["K"], "img": scene.rgb(t["im"]),
                                                      "mask": t["mask_full"]} for t in tests])
        res_obj["oracle_test_fit"] = evaluate(cad_render(oracle))
        print(json.dumps({k: v for k, v in res_obj.items() if isinstance(v, dict)}), flush=True)
        if args.references_only:
            report["objects"][obj] = res_obj
            write_json(out / "texture_benchmark.json", report)
            continue
        # ---- pretraining (CAD only), shared by all runs of this object
        fcfg = FieldConfig(geo_depth=args.geo_depth, geo_width=args.geo_width, geo_skip=args.geo_depth // 2,
                           head_width=args.head_width)
        t0 = time.perf_counter()
        pre = pretrain_geometry(mesh, PretrainConfig(iters=args.pretrain_iters, field=fcfg,
                                                     seed=args.seed, progress=False), out / f"obj{obj}")
        res_obj["pretrain"] = {"iters": args.pretrain_iters, "seconds": time.perf_counter() - t0,
                               "final": {k: float(np.mean(pre.history[k][-20:])) for k in ("rgb", "mask", "depth")}}
        print("pretrain", json.dumps(res_obj["pretrain"]), flush=True)
        runs = [("noisy_adv_reg", "noisy", True, True)]
        if not args.no_refine_run:
            runs.append(("noisy_refined", "noisy", True, True))
        if not args.no_gt_run:
            runs.append(("gt_adv_reg", "gt", True, True))
        if args.ablation:
            runs += [("noisy_none", "noisy", False, False), ("noisy_adv", "noisy", True, False),
                     ("noisy_reg", "noisy", False, True)]
        grids = {}
        for name, key, adv, reg in runs:
            masks = train_masks if key == "noisy" else {im: inputs["gt"][im][1] for im in train_ids}
            views = [TextureDataset.make_view(im, rgb[im], scene.camera(im).cam_K, inputs[key][im][0], caster,
                                              masks[im], args.crop) for im in train_ids]
            # masks z-buffered at the poses follow refined poses; masks of the photo stay
            dset = TextureDataset([v for v in views if v is not None], mesh, caster, args.crop,
                                  masks_from_poses=key == "noisy" and args.masks == "pose")
            cfg = TextureConfig(iters=args.iters, batch_images=args.batch_images, use_adv=adv, use_reg=reg,
                                lr=args.lr, lr_end=args.lr / 10, lambda_transient=args.lambda_transient,
                                texture_encoding=args.texture_encoding, static_pe_freqs=args.static_pe_freqs,
                                static_view_dirs=args.view_dirs, static_colour=args.static_colour,
                                grid_cell_px=args.grid_cell_px,
                                refine=RefineConfig(enabled=name == "noisy_refined"),
                                seed=args.seed, progress=False, ckpt_every=0)
            tr = TextureTrainer(pre, dset, cfg, out / f"obj{obj}" / name)
            curve = []
            fld_render = lambda t, f=None: render_view(f or tr.field, caster, t["T"], t["K"], 0, 0,  # noqa: E731
                                                       crop=t["crop"]).rgb
            t0 = time.perf_counter()

            def cb(trainer, t0=t0, curve=curve):
                tt = time.perf_counter()
                e = evaluate(fld_render)
                curve.append({"iter": trainer.iteration, "train_seconds": trainer.history["time"][-1], **e})
                print(f"  {name} it {trainer.iteration}: {e}", flush=True)

            ev = args.eval_every if name == "noisy_adv_reg" else 0
            tr.train(resume=False, callback=cb if ev else None, callback_every=ev)
            train_s = tr.history["time"][-1]
            r = evaluate(fld_render)
            r.update({"iters": args.iters, "train_seconds": train_s, "seconds_per_iter": train_s / args.iters,
                      "final_mse": float(np.mean(tr.history["mse"][-20:])), "curve": curve})
            if curve:
                fin = r["psnr"]
                hit = [c for c in curve if c["psnr"] >= fin - 0.3]
                r["seconds_to_within_0.3dB_of_final"] = hit[0]["train_seconds"] if hit else train_s
            if tr.refiner is not None:  # training-pose errors against GT, before and after
                T_ref = tr.refined_poses()
                T_in = [v.T_m2c for v in dset.views]
                T_gt = [inputs["gt"][v.im_id][0] for v in dset.views]

                def errs(Ts):
                    # both rotations projected onto SO(3) first: LM-O's GT rotations are up to 1 % off
                    # orthonormal (the can's median 0.17 %), which makes trace(R R_gt^T) exceed 3 and the
                    # clipped arccos read errors of a few degrees as 0
                    Ts, Tg = np.stack(Ts), np.stack(T_gt)
                    re = rotation_error_deg(project_to_so3(Ts[:, :3, :3]), project_to_so3(Tg[:, :3, :3]))
                    return float(np.median(re)), float(np.median(np.linalg.norm(Ts[:, :3, 3] - Tg[:, :3, 3], axis=1)))
                r["pose_error_before"], r["pose_error_after"] = errs(T_in), errs(T_ref)
                rep = tr.refinement_report()
                r["dropped_im_ids"], r["kept_initial_im_ids"] = rep["dropped_im_ids"], rep["kept_initial_im_ids"]
            res_obj[name] = r
            print(name, json.dumps({k: v for k, v in r.items() if k != "curve"}), flush=True)
            if name == ("noisy_adv_reg" if args.no_refine_run else "noisy_refined"):  # the default: baked
                if tr.refiner is not None:
                    dset.set_poses(tr.refined_poses())  # the bake's coverage at the refined poses
                grids["learned"] = [fld_render(t) for t in tests[:4]]
                if not args.no_bake:
                    res_obj["baked_noisy"] = bake_and_check(tr, mesh, obj, out / f"obj{obj}" / "baked",
                                                            evaluate, cad_render, args.bake_resolution)
                    print("baked_noisy", json.dumps(res_obj["baked_noisy"]), flush=True)
        res_obj["object_seconds"] = time.perf_counter() - t_obj
        report["objects"][obj] = res_obj
        write_json(out / "texture_benchmark.json", report)
        if args.figures and grids:
            rows = [[t["real"], np.where(t["vis"][..., None], t["real"], t["real"] * 0.3),
                     cad_render(mesh)(t), cad_render(navg)(t), g] for t, g in zip(tests[:4], grids["learned"])]
            write_image(Path(args.figures) / f"texture_obj{obj}_grid.png", image_grid(rows))
    # ---- summary table
    print("\n| object | CAD | mean | naive avg (noisy) | naive avg (GT) | learned noisy | learned noisy, refined | "
          "baked noisy | learned GT | test-fit oracle |  (PSNR dB (SSIM))")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for obj, r in report["objects"].items():
        f = lambda k: f"{r[k]['psnr']:.2f} ({r[k]['ssim']:.3f})" if k in r else "-"  # noqa: E731
        print(f"| {obj} | {f('cad_colours')} | {f('mean_colour')} | {f('naive_vertex_average_noisy')} | "
              f"{f('naive_vertex_average_gt')} | {f('noisy_adv_reg')} | {f('noisy_refined')} | {f('baked_noisy')} | "
              f"{f('gt_adv_reg')} | {f('oracle_test_fit')} |")
    if any("noisy_refined" in r for r in report["objects"].values()):
        print(f"\ntraining masks: {args.masks}" + (" (GT visible masks, the stand-in for an estimator's)"
                                                   if args.masks == "photo" else ""))
        print("\n| object | training-pose error before -> after (median deg / mm) | dropped views | "
              "kept initial (guard) | s without / with refinement | ratio |")
        print("|---|---|---|---|---|---|")
        for obj, r in report["objects"].items():
            if "noisy_refined" not in r:
                continue
            q, n = r["noisy_refined"], r["noisy_adv_reg"]
            (b0, b1), (a0, a1) = q["pose_error_before"], q["pose_error_after"]
            print(f"| {obj} | {b0:.2f} / {b1:.2f} -> {a0:.2f} / {a1:.2f} | {q['dropped_im_ids']} | "
                  f"{len(q.get('kept_initial_im_ids', []))} | {n['train_seconds']:.0f} / {q['train_seconds']:.0f} | {q['train_seconds'] / n['train_seconds']:.2f}x |")
    print("\nobject | s/iter | train min | Blender render of the baked OBJ vs field (dB)")
    for obj, r in report["objects"].items():
        n = r.get("noisy_adv_reg", {})
        b = r.get("baked_noisy", {}).get("blender_vs_field_psnr")
        print(f"{obj} | {n.get('seconds_per_iter', float('nan')):.2f} | {n.get('train_seconds', 0) / 60:.1f} | "
              f"{b if b is None else round(b, 2)}")
    if args.ablation:
        print("\nablation (noisy poses): object | none | +E_adv | +E_reg | both")
        for obj, r in report["objects"].items():
            print(obj, "|", " | ".join(f"{r[k]['psnr']:.2f}" for k in ("noisy_none", "noisy_adv", "noisy_reg",
                                                                       "noisy_adv_reg") if k in r))
    print(f"\nwritten {out / 'texture_benchmark.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
