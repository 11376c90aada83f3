"""Training and inference throughput of PoseNet, variants measured in the same run on the same crops.

``--compare layout`` (default): the former setting (NCHW activations, AdamW's per-parameter loop on a
CPU: the baseline) against the fused AdamW, and the fused AdamW with NHWC (channels_last)
activations, the default. ``--compare backbones``: the from-scratch ResNet encoder at 64 px (the
baseline) against the ImageNet-pretrained EfficientNet-Lite0 at 64 and 128 px, and the ResNet at 128 px
(with the full decoder, and with a narrower finest level: ``decoder_fine_width``). ``--compare bf16``: fp32
(the baseline) against bf16 autocast of the forward pass (``PoseTrainConfig.bf16``), at --input-size.

    python benchmarks/pose_throughput.py [--compare layout|backbones|bf16] [--obj-id 1] [--iters 40] [--rounds 5]
                                         [--threads N] [--input-size 64] [--device cpu]

Ray-casts 256 labelled crops of the LM-O model (as pretraining does), then times whole
PoseTrainer.step() calls (batch assembly, augmentation, forward, the losses with the
Patch-PnP head, backward, AdamW) and eval-mode forward passes (batch 32). The
variants take turns for --rounds rounds so that drift in machine speed hits all alike;
the figure per variant is its median round. Prints crops/s and the ratio to the baseline.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--obj-id", type=int, default=1)
    ap.add_argument("--iters", type=int, default=40, help="training steps per round and layout")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--compare", choices=("layout", "backbones", "bf16"), default="layout")
    ap.add_argument("--input-size", type=int, default=64, help="--compare layout: the crop side")
    ap.add_argument("--threads", type=int, default=None, help="default: all cores")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dataset", default=str(LMO))
    args = ap.parse_args(argv)

    import torch

    from texpose.data.bop import BopDataset
    from texpose.pose.config import PoseModelConfig, PoseTrainConfig
    from texpose.pose.run import load_objects
    from texpose.pose.synth import SynthConfig, synth_crops
    from texpose.pose.train import PoseTrainer
    from texpose.runinfo import autocast_ctx, set_threads

    threads = set_threads(args.threads)
    ds = BopDataset(args.dataset)
    objs, casters = load_objects(ds, [args.obj_id])
    # name: (PoseModelConfig overrides, fused AdamW); the first is the baseline of the ratios
    S = args.input_size
    variants = {"layout": {"NCHW, AdamW loop": ({"input_size": S, "channels_last": False}, False),
                           "NCHW, fused AdamW": ({"input_size": S, "channels_last": False}, True),
                           "NHWC, fused AdamW (default)": ({"input_size": S}, True)},
                "backbones": {"resnet, 64 px (default)": ({"input_size": 64}, True),
                              "efficientnet-lite0, 64 px": ({"input_size": 64, "backbone": "efficientnet-lite0"}, True),
                              "resnet, 128 px": ({"input_size": 128}, True),
                              "resnet, 128 px, finest decoder level 32 ch": ({"input_size": 128,
                                                                             "decoder_fine_width": 32}, True),
                              "resnet, 128 px, finest decoder level 16 ch": ({"input_size": 128,
                                                                             "decoder_fine_width": 16}, True),
                              "efficientnet-lite0, 128 px": ({"input_size": 128, "backbone": "efficientnet-lite0"},
                                                             True)},
                "bf16": {"fp32 (default)": ({"input_size": S}, True), "bf16 autocast": ({"input_size": S}, True, True)},
                }[args.compare]
    banks = {size: synth_crops(casters[0].mesh, 256, size, np.random.default_rng(0), SynthConfig(views="upper"),
                               syms=objs[0].syms, caster=casters[0], progress=False)
             for size in sorted({v[0]["input_size"] for v in variants.values()})}
    xs = {size: torch.from_numpy(b.rgb[:32]).permute(0, 3, 1, 2).float().div(255).to(args.device)
          for size, b in banks.items()}
    train_rate = {k: [] for k in variants}
    infer_rate = {k: [] for k in variants}
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for name, (mcfg, fused, *bf16) in variants.items():
            cfg = PoseTrainConfig(obj_ids=[args.obj_id], device=args.device, seed=0, threads=args.threads,
                                  model=PoseModelConfig(patch_pnp=True, **mcfg), bf16=bool(bf16))
            tr = trainers[name] = PoseTrainer(cfg, objs, banks[mcfg["input_size"]], Path(tmp) / f"v{len(trainers)}",
                                              resume=False, progress=False)
            if not fused:
                tr.opt = torch.optim.AdamW(tr.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
            for _ in range(3):  # warm-up: oneDNN picks its kernels on the first calls
                tr.step()
        for _ in range(args.rounds):
            for name, tr in trainers.items():
                t0 = time.perf_counter()
                for _ in range(args.iters):
                    tr.step()
                sync_device(args.device)
                train_rate[name].append(args.iters * tr.cfg.batch_size / (time.perf_counter() - t0))
                tr.model.eval()
                x = xs[tr.cfg.model.input_size]
                with torch.inference_mode(), autocast_ctx(args.device, tr.bf16):
                    tr.model(x)
                    t0 = time.perf_counter()
                    for _ in range(args.iters):
                        tr.model(x)
                    sync_device(args.device)
                infer_rate[name].append(args.iters * len(x) / (time.perf_counter() - t0))
    print(f"PoseNet, patch-PnP head, batch 32, {threads} threads, {args.device}, "
          f"median of {args.rounds} rounds of {args.iters} iterations")
    print("| variant | train crops/s | ratio | inference crops/s | ratio |")
    print("|---|---|---|---|---|")
    base = next(iter(variants))
    base_t, base_i = statistics.median(train_rate[base]), statistics.median(infer_rate[base])
    for name in variants:
        t, i = statistics.median(train_rate[name]), statistics.median(infer_rate[name])
        print(f"| {name} | {t:.1f} | {t / base_t:.2f} | {i:.1f} | {i / base_i:.2f} |")
    return 0


def sync_device(device: str) -> None:
    """Wait for queued CUDA work, so that timings include it."""
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


if __name__ == "__main__":
    sys.exit(main())
