"""Pose estimator benchmark: train on ray-cast crops of one LM-O model, test on the real LM-O images.

    python benchmarks/pose.py --obj-id 5 --minutes 8 [--crops 3000] [--input-size 64] [--threads N]

Steps: (1) ray-cast N labelled crops of the CAD model with its own colours (random
poses at LM-O distances, random light, occluders, procedural backgrounds), timed;
(2) train PoseNet from scratch for the budget (anneal ending at the budget);
(3) predict on all real images of ../shared/data/lmo scene 2 from the GT amodal
boxes with the fixed seeded jitter (texpose.pose.predict.gt_detections, seed 0)
and evaluate with texpose.eval (ADD(-S) @0.1d, proj-2D @5px, 5cm5deg). Also the
same network on held-out ray-cast crops (the sim-to-sim number), to separate the
domain gap from the optimisation. Prints throughput: crops/s of ray casting and
training, ms/crop of inference (network + PnP).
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-id", type=int, default=5)
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--crops", type=int, default=3000)
    ap.add_argument("--input-size", type=int, default=64)
    ap.add_argument("--backbone", default="resnet", choices=["resnet", "efficientnet-lite0"])
    ap.add_argument("--patch-pnp", action="store_true")
    ap.add_argument("--pose", default="pnp", choices=["pnp", "head", "hybrid"])
    ap.add_argument("--threads", type=int, default=None, help="default: all cores")
    ap.add_argument("--views", default="upper", choices=["upper", "sphere"],
                    help="training rotations: upper hemisphere over the model's xy plane (LineMOD / BOP PBR "
                         "convention) or uniform SO(3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "runs" / "bench_pose"))
    ap.add_argument("--dataset", default=str(LMO))
    args = ap.parse_args(argv)

    from texpose.data.bop import BopDataset
    from texpose.eval.evaluate import EvalConfig, evaluate
    from texpose.pose.bank import CropBank
    from texpose.pose.run import load_objects
    from texpose.pose.config import PoseModelConfig, PoseTrainConfig
    from texpose.pose.predict import predict_dataset
    from texpose.pose.synth import SynthConfig, synth_crops
    from texpose.pose.train import PoseTrainer
    from texpose.runinfo import set_threads

    threads = set_threads(args.threads)
    out = Path(args.out)
    ds = BopDataset(args.dataset)
    objs, casters = load_objects(ds, [args.obj_id])
    rng = np.random.default_rng(args.seed)
    synth = SynthConfig(views=args.views)
    t0 = time.perf_counter()
    cache = out / f"crops_{args.obj_id}_{args.input_size}_{args.crops}_{args.views}_{args.seed}.npz"
    if cache.is_file():
        bank = CropBank.load(cache)
        t_gen = float("nan")
    else:
        bank = synth_crops(casters[0].mesh, args.crops, args.input_size, rng, synth, 0, objs[0].syms,
                           casters[0])
        t_gen = time.perf_counter() - t0
        bank.save(cache)
    held = synth_crops(casters[0].mesh, 200, args.input_size, np.random.default_rng(10_000 + args.seed),
                       synth, 0, objs[0].syms, casters[0], progress=False)
    cfg = PoseTrainConfig(obj_ids=[args.obj_id], minutes=args.minutes, seed=args.seed, threads=threads,
                          model=PoseModelConfig(input_size=args.input_size, patch_pnp=args.patch_pnp,
                                                backbone=args.backbone))
    run = out / (f"run_{args.obj_id}_{args.backbone}_{args.input_size}_{args.minutes}m_"
                 f"{'head' if args.patch_pnp else 'pnp'}")
    trainer = PoseTrainer(cfg, objs, bank, run, resume=False)
    ck = trainer.train()
    hist = trainer.history
    train_rate = sum(cfg.batch_size for _ in range(trainer.iteration)) / max(trainer.elapsed, 1e-9)

    # sim-to-sim: held-out ray-cast crops
    sim = sim_eval(ck, held, objs[0], casters[0].mesh.vertices, args.pose)

    t1 = time.perf_counter()
    res = predict_dataset(ck, ds, [2], run / "pred", mode=args.pose, obj_ids=[args.obj_id], progress=False)
    t_pred = time.perf_counter() - t1
    from texpose.data.results import read_results

    ests = read_results(res)
    rep = evaluate(ds, ests, EvalConfig(scene_ids=[2], obj_ids=[args.obj_id]))
    n_inst = rep.per_object[args.obj_id]["n"]
    ms_crop = 1000 * np.mean([e.time for e in ests]) if ests else float("nan")
    summary = {"obj_id": args.obj_id, "threads": threads, "views": args.views, "minutes": args.minutes,
               "backbone": args.backbone, "input_size": args.input_size,
               "pose": args.pose, "train_crops": len(bank), "raycast_crops_per_s": len(bank) / t_gen if t_gen == t_gen
               else None, "train_iterations": trainer.iteration, "train_crops_per_s": train_rate,
               "final_loss": hist[-1] if hist else None, "sim_heldout": sim, "lmo": rep.per_object[args.obj_id],
               "lmo_instances": n_inst, "lmo_estimates": len(ests), "infer_ms_per_crop": ms_crop,
               "predict_wall_s": t_pred}
    print(json.dumps(summary, indent=1, default=float))
    print(rep.table())
    (run / "bench.json").write_text(json.dumps(summary, indent=1, default=float))
    return 0


def sim_eval(ck, bank, obj, pts, mode, caster=None, obj_index: int = 0, batch: int = 100,
             per_crop: bool = False) -> dict:
    """The model on ray-cast crops in their own camera (crop-space PnP, procedural backgrounds, no colour
    jitter): ADD(-S) recall, 5 cm 5 deg recall, median rotation error (deg), translation error (mm) and
    depth error |z_pred / z_gt - 1|. ``ck``: a single-object checkpoint file, or a PoseNet in memory
    (head ``obj_index``; its train / eval mode is restored). ``caster`` (the object's MeshRaycaster) and a
    model with the amodal mask: also "<mode> + silhouette" (predict's refine), under "silhouette".
    ``per_crop``: also each crop's rotation error (deg), "re_deg", and whether ADD(-S) holds, "add_s_ok"."""
    import torch

    from texpose.eval.pose_metrics import AdiMetric, add_error, re_te
    from texpose.geometry.camera import ZoomCrop
    from texpose.pose.augment import Augmenter
    from texpose.pose.config import AugmentConfig
    from texpose.pose.model import decode_site
    from texpose.pose.pnp import pose_from_maps
    from texpose.pose.predict import PosePredictor
    from texpose.pose.silhouette import fit_translation

    model = ck if isinstance(ck, torch.nn.Module) else PosePredictor(ck, mode=mode).model
    was_training = model.training
    model.eval()
    S = model.cfg.input_size
    gen = torch.Generator().manual_seed(123)
    aug = Augmenter(AugmentConfig(p_blur=0, noise_std=0, brightness=0, contrast=0, saturation=0, hue=0))
    outs = []
    with torch.no_grad():
        for a in range(0, len(bank), batch):
            img = torch.from_numpy(bank.rgb[a:a + batch]).permute(0, 3, 1, 2).float() / 255
            img = aug(img, torch.from_numpy(bank.fg[a:a + batch]), gen)  # uint8 coverage: the augmenter scales it
            o = model(img, torch.full((len(img),), obj_index, dtype=torch.long))
            outs.append({k: v.float() for k, v in o.items()})
    model.train(was_training)
    out = {k: torch.cat([o[k] for o in outs]) for k in outs[0]}
    prob = torch.sigmoid(out["mask_logits"])[:, 0].numpy()
    amodal = torch.sigmoid(out["amodal_logits"])[:, 0].numpy() if "amodal_logits" in out else None
    xyz = out["xyz"].permute(0, 2, 3, 1).numpy()
    T_head = None
    if "site" in out:
        T_head = decode_site(out["rot6d_allo"], out["site"], torch.from_numpy(bank.K_crop).float(), S,
                             torch.full((len(bank),), obj.nocs.diag)).double().numpy()
    grid = ZoomCrop(((S - 1) / 2, (S - 1) / 2), float(S), S // 2)  # the output grid in crop pixels
    metric = AdiMetric(pts) if obj.syms is not None else None
    poses = {"": [], "silhouette": []}
    for i in range(len(bank)):
        r = pose_from_maps(xyz[i], prob[i], grid, bank.K_crop[i], obj.nocs)
        T = r.T_m2c
        if mode == "head" or (T is None and T_head is not None):
            T = T_head[i]
        elif mode == "hybrid":
            T = T.copy()
            T[:3, 3] = T_head[i][:3, 3]
        poses[""].append(T)
        if caster is not None and amodal is not None:
            poses["silhouette"].append(None if T is None else
                                       fit_translation(caster, T, grid.K(bank.K_crop[i]), amodal[i]))

    def score(Ts):
        errs, re, te, dz = [], [], [], []
        for i, T in enumerate(Ts):
            if T is None:
                errs.append(np.inf); re.append(np.inf); te.append(np.inf); dz.append(np.inf)
                continue
            e = metric(T, bank.T_m2c[i])[0] if metric else add_error(T, bank.T_m2c[i], pts)[0]
            a, b = re_te(T, bank.T_m2c[i])
            errs.append(e); re.append(a[0]); te.append(b[0])
            dz.append(abs(T[2, 3] / bank.T_m2c[i][2, 3] - 1.0))
        errs, re, te = map(np.asarray, (errs, re, te))
        r = {"add_s_recall": float(np.mean(errs < 0.1 * obj.diameter)),
             "cm5deg5_recall": float(np.mean((re < 5) & (te < 50))), "median_re_deg": float(np.median(re)),
             "median_te_mm": float(np.median(te)), "median_depth_error": float(np.median(dz))}
        if per_crop:
            r.update(re_deg=re.tolist(), add_s_ok=(errs < 0.1 * obj.diameter).tolist())
        return r

    res = score(poses[""])
    if poses["silhouette"]:
        res["silhouette"] = score(poses["silhouette"])
    return res


if __name__ == "__main__":
    sys.exit(main())
