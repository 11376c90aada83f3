"""Step time of the texture learner in fp32 and in bf16 autocast, measured in the same run.

    python benchmarks/texture_throughput.py [--obj-id 12] [--iters 8] [--rounds 3] [--threads N]
                                            [--images 24] [--device cpu]

bf16 autocast is fast where the hardware has bf16 units (a CPU with AVX512-BF16 or AMX, a
CUDA GPU); elsewhere oneDNN emulates it. ``bf16=None`` (the default of the texture configs)
picks it only where it is native (``texpose.texture.rays.bf16_fast``). This times whole
geometry-pretraining steps (1024 rays, shell + front samples, backward through h_sigma)
and whole texture-learning steps (8 images x (16x16 patch + 256 pixels), E_rec + E_adv with
R1 + E_reg through VGG) of the pipeline's defaults (widths 128, 128 px crops) on LM-O views
of one object at its GT poses (a benchmark may read GT). The variants take turns for
--rounds rounds; each figure is the median round. Prints s/step and the ratio to fp32.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-id", type=int, default=12)
    ap.add_argument("--scene-id", type=int, default=2)
    ap.add_argument("--images", type=int, default=24, help="training views (the first images showing the object)")
    ap.add_argument("--iters", type=int, default=8, help="steps per round and variant")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warm-iters", type=int, default=150, help="fp32 pretraining steps before timing "
                    "(an untrained field is empty, and empty samples are skipped)")
    ap.add_argument("--threads", type=int, default=None, help="default: all cores")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dataset", default=str(LMO))
    args = ap.parse_args(argv)


    from texpose.data.bop import BopDataset
    from texpose.runinfo import set_threads
    from texpose.texture.data import TextureDataset, read_initial_poses, synthetic_views
    from texpose.texture.field import FieldConfig
    from texpose.texture.rays import bf16_fast
    from texpose.texture.trainer import PretrainConfig, TextureConfig, TextureTrainer, pretrain_geometry

    from pose_throughput import sync_device as _sync  # benchmarks/ is this script's folder

    threads = set_threads(args.threads)
    scene = BopDataset(args.dataset).scene(args.scene_id, "test")
    poses, _ = read_initial_poses(str(scene.path / "scene_gt.json"), args.obj_id, args.scene_id)
    ims = sorted(poses)[:args.images]
    ds = TextureDataset.from_bop(args.dataset, args.scene_id, args.obj_id, {i: poses[i] for i in ims},
                                 crop_size=128, im_ids=ims, progress=False)
    fcfg = FieldConfig(geo_width=128, head_width=128)
    pcfg = PretrainConfig(field=fcfg, device=args.device, progress=False)
    pool = synthetic_views(ds.mesh, pcfg.n_views, pcfg.view_size, np.random.default_rng(0),
                           box_scale=pcfg.sampler.box_scale)
    pre = pretrain_geometry(ds.mesh, PretrainConfig(iters=args.warm_iters, field=fcfg, device=args.device,
                                                    bf16=False, progress=False), pool=pool)
    variants = {"fp32": False, "bf16 autocast": True}
    trainers = {k: TextureTrainer(pre, ds, TextureConfig(iters=10 ** 6, device=args.device, bf16=b, seed=0,
                                                         progress=False, ckpt_every=0))
                for k, b in variants.items()}
    t_pre = {k: [] for k in variants}
    t_tex = {k: [] for k in variants}
    for k, b in variants.items():  # warm-up: oneDNN picks its kernels on the first calls
        pretrain_geometry(ds.mesh, PretrainConfig(iters=2, field=fcfg, device=args.device, bf16=b,
                                                  progress=False), pool=pool)
        trainers[k].step()
    for _ in range(args.rounds):
        for k, b in variants.items():
            t0 = time.perf_counter()
            pretrain_geometry(ds.mesh, PretrainConfig(iters=args.iters, field=fcfg, device=args.device, bf16=b,
                                                      progress=False), pool=pool)
            _sync(args.device)
            t_pre[k].append((time.perf_counter() - t0) / args.iters)
            t0 = time.perf_counter()
            for _ in range(args.iters):
                trainers[k].step()
            _sync(args.device)
            t_tex[k].append((time.perf_counter() - t0) / args.iters)
    print(f"texture learner, obj {args.obj_id}, {len(ds)} views, {threads} threads, {args.device}, "
          f"native bf16: {bf16_fast(args.device)}; median of {args.rounds} rounds of {args.iters} steps")
    print("| variant | pretraining s/step | speed vs fp32 | texture s/step | speed vs fp32 |")
    print("|---|---|---|---|---|")
    bp, bt = statistics.median(t_pre["fp32"]), statistics.median(t_tex["fp32"])
    for k in variants:
        p, t = statistics.median(t_pre[k]), statistics.median(t_tex[k])
        print(f"| {k} | {p:.3f} | {bp / p:.2f} | {t:.3f} | {bt / t:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
