"""Render benchmark: labelled frames per second, ours against a BlenderProc-style
configuration of the same scenes, measured in the same run (ratios are what
count on a shared machine), plus label accuracy against ray casting.

Scenes (LM-O models from ../shared/data/lmo, HDRI world from the bpy wheel; --recipe another of
texpose/render/blender_scenes/):
  crop128: one model (duck) at random views, a 128x128 zoomed crop per frame;
  scene640: the 8 LM-O models at the ground-truth poses of real images, 640x480.
Configurations:
  ours: labels from the same render (pixel-centre samples), 8 spp with
        adaptive sampling (0.05), no OIDN (its set-up costs ~0.5 s per frame
        here), persistent scene updated in place, light tree off, 3 bounces;
  blenderproc: 50 spp, adaptive threshold 0.01, OIDN, 3 bounces, 1.5 px
        filter, plus a separate label render (as BlenderProc's BOP recipe).
Each configuration runs as one worker process with all cores; "ours x2" also
runs 2 single-thread shards in parallel (how texpose renders by default).
Throughput = frames / summed per-frame time (process start-up, ~5 s, excluded
and printed separately).

    python benchmarks/render.py [--crops 12] [--scenes 4] [--repeats 2] [--out DIR] [--device cpu]
    python benchmarks/render.py --quality [--configs "8 spp;8 spp + oidn fast"] [--only crop128] [--recipe plain]

--quality: PSNR / SSIM against a converged reference of the same frames, over the frame, inside the
objects' masks and in the 2 px inside their silhouettes.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from texpose.geometry.mesh import load_mesh  # noqa: E402
from texpose.geometry.raycast import MeshRaycaster  # noqa: E402
from texpose.render.accuracy import chunk_accuracy  # noqa: E402
from texpose.render.runner import run_job  # noqa: E402
from texpose.render.spec import job_from_dict  # noqa: E402

LMO = REPO / ".." / "shared" / "data" / "lmo"
OURS = {"samples": 8, "adaptive_threshold": 0.05, "denoise": "none", "max_bounces": 3}
BPROC = {"samples": 50, "adaptive_threshold": 0.01, "denoise": "cycles", "max_bounces": 3,
         "label_render": "separate", "filter_width": 1.5}
# the converged reference of the quality measure: the same frames (scene, seed, light, poses)
REFERENCE = {"samples": 1024, "adaptive_threshold": 0.002, "denoise": "none", "max_bounces": 3}
# ... and for anti-aliased colour (a 1.5 px pixel filter, labels from a separate point-sampled pass)
REFERENCE_AA = {**REFERENCE, "label_render": "separate", "filter_width": 1.5}
QUALITY_CONFIGS = {
    "8 spp": {**OURS},
    "4 spp + oidn fast": {**OURS, "samples": 4, "denoise": "oidn", "denoise_quality": "fast"},
    "8 spp + oidn fast": {**OURS, "denoise": "oidn", "denoise_quality": "fast"},
    "16 spp + oidn fast": {**OURS, "samples": 16, "denoise": "oidn", "denoise_quality": "fast"},
    "8 spp + oidn fast, world kept": {**OURS, "denoise": "oidn", "denoise_quality": "fast", "denoise_world": "keep"},
    "8 spp + oidn fast, world filtered": {**OURS, "denoise": "oidn", "denoise_quality": "fast",
                                          "denoise_world": "filter"},
    "8 spp + oidn balanced": {**OURS, "denoise": "oidn", "denoise_quality": "balanced"},
    "8 spp + oidn fast, clamp 1": {**OURS, "denoise": "oidn", "denoise_quality": "fast", "clamp_indirect": 1.0},
    "16 spp + oidn fast, clamp 1": {**OURS, "samples": 16, "denoise": "oidn", "denoise_quality": "fast",
                                    "clamp_indirect": 1.0},
    "8 spp, no adaptive + oidn fast": {**OURS, "adaptive_threshold": 0.0, "denoise": "oidn", "denoise_quality": "fast"},
    "4 spp + oidn fast, AA": {**OURS, "samples": 4, "denoise": "oidn", "denoise_quality": "fast",
                              "label_render": "separate", "filter_width": 1.5},
    "8 spp + oidn fast, AA": {**OURS, "denoise": "oidn", "denoise_quality": "fast", "label_render": "separate",
                              "filter_width": 1.5},
    "32 spp + oidn balanced": {**OURS, "samples": 32, "denoise": "oidn", "denoise_quality": "balanced"},
    # more samples only where needed: pixels may stop after 4 samples (Cycles' automatic minimum is ~40)
    "16 spp, adaptive 0.05 from 4 + oidn fast": {**OURS, "samples": 16, "adaptive_min_samples": 4, "denoise": "oidn",
                                                 "denoise_quality": "fast"},
    "24 spp, adaptive 0.05 from 4 + oidn fast": {**OURS, "samples": 24, "adaptive_min_samples": 4, "denoise": "oidn",
                                                 "denoise_quality": "fast"},
    "24 spp, adaptive 0.1 from 4 + oidn fast": {**OURS, "samples": 24, "adaptive_threshold": 0.1,
                                                "adaptive_min_samples": 4, "denoise": "oidn", "denoise_quality": "fast"},
    "32 spp, adaptive 0.1 from 8 + oidn fast": {**OURS, "samples": 32, "adaptive_threshold": 0.1,
                                                "adaptive_min_samples": 8, "denoise": "oidn", "denoise_quality": "fast"},
    "blenderproc": BPROC,
}


def scene_jobs(out: Path, n_crops: int, n_scenes: int, recipe: str = "hdri") -> dict[str, dict]:
    sc = (LMO / "test" / "000002").resolve()
    models = sorted((LMO / "models").resolve().glob("obj_*.ply"))
    gt = json.loads((sc / "scene_gt.json").read_text())
    ids = sorted(int(k) for k in gt)[: n_scenes]
    return {
        "crop128": {"objects": [{"path": str(LMO.resolve() / "models" / "obj_000009.ply"), "obj_id": 9}],
                    "num_frames": n_crops, "seed": 1, "crop": {"enabled": True, "size": 128},
                    "pose": {"random": {"distance_mm": [400.0, 1000.0]}}, "recipe": {"name": recipe}},
        "scene640": {"objects": [{"path": str(p), "obj_id": int(p.stem[4:])} for p in models],
                     "pose": {"kind": "list", "scene_gt": str(sc / "scene_gt.json"),
                              "scene_camera": str(sc / "scene_camera.json"), "im_ids": ids},
                     "camera": {"width": 640, "height": 480}, "recipe": {"name": recipe}},
    }


def run(name: str, base: dict, render: dict, out: Path, shards: int, threads: int, device: str) -> dict:
    d = json.loads(json.dumps(base))
    d["out_dir"] = str(out / name)
    d["shards"] = d["workers"] = shards
    d["render"] = {**render, "threads": threads, "device": device}
    job = job_from_dict(d).validate()
    t0 = time.perf_counter()
    run_job(job, threads=threads, progress=False)
    wall = time.perf_counter() - t0
    frames, setup = [], []
    for p in sorted((out / name / "logs").glob("*.timing.json")):
        t = json.loads(p.read_text())
        frames.append(t["frames"])
        setup.append(t["setup_s"])
    # steady state: skip each process's first frame (kernel loading), sum the shards' rates
    steady = [f[1:] if len(f) > 1 else f for f in frames if f]  # a 1-frame shard keeps its frame
    rate = sum(len(f) / sum(x["total_s"] for x in f) for f in steady)
    allf = [x for f in steady for x in f]
    keys = ("render_s", "blender_io_s", "labels_s", "write_s")
    breakdown = {k: float(np.mean([x[k] for x in allf])) for k in keys}
    return {"name": name, "fps": rate, "wall_s": wall, "setup_s": float(np.mean(setup)),
            "first_frame_s": float(np.mean([f[0]["total_s"] for f in frames])), **breakdown}


def accuracy(out: Path, name: str, casters) -> dict:
    chunks = sorted((out / name / "train_pbr").iterdir())
    accs = [chunk_accuracy(c, casters) for c in chunks]
    return {"iou_min": min(a.iou_min for a in accs), "centroid_px_max": max(a.centroid_px_max for a in accs),
            "depth_mm_median": float(np.median([a.depth_mm_median for a in accs])),
            "reproj_px_max": max(a.reproj_px_max for a in accs)}


def _images(out: Path, name: str, sub: str) -> dict[str, np.ndarray]:
    import cv2

    return {p.name: cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            for p in sorted((out / name / "train_pbr").glob(f"*/{sub}/*.png"))}


def image_quality(out: Path, name: str, ref: str) -> dict:
    """PSNR / SSIM (11 x 11 Gaussian, kornia) of run ``name``'s RGB against run ``ref``'s over whole
    frames and inside the union of the objects' visible masks (the reference's)."""
    import cv2
    import kornia
    import torch

    got, want = _images(out, name, "rgb"), _images(out, ref, "rgb")
    masks = _images(out, ref, "mask_visib")
    ps_f, ps_m, ps_b, ss_f, ss_m = [], [], [], [], []
    ring = np.ones((5, 5), np.uint8)
    for k, a in want.items():
        b = got[k]
        stem = k.split(".")[0]
        m = np.zeros(a.shape[:2], bool)
        for mk, mv in masks.items():
            if mk.startswith(stem + "_"):
                m |= mv > 0
        a32, b32 = a.astype(np.float64) / 255, b.astype(np.float64) / 255
        se = ((a32 - b32) ** 2).mean(-1)
        ps_f.append(-10 * np.log10(max(se.mean(), 1e-12)))
        ps_m.append(-10 * np.log10(max(se[m].mean(), 1e-12)) if m.any() else np.nan)
        band = m & ~(cv2.erode(m.astype(np.uint8), ring) > 0)  # the 2 px inside the silhouettes
        ps_b.append(-10 * np.log10(max(se[band].mean(), 1e-12)) if band.any() else np.nan)
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).permute(2, 0, 1)[None].float()  # noqa: E731
        ss = kornia.metrics.ssim(t(a32), t(b32), 11).mean(1)[0].numpy()
        ss_f.append(ss.mean())
        ss_m.append(ss[m].mean() if m.any() else np.nan)
    f = lambda v: float(np.nanmean(v))  # noqa: E731
    return {"psnr_frame": f(ps_f), "psnr_mask": f(ps_m), "ssim_frame": f(ss_f), "ssim_mask": f(ss_m),
            "psnr_mask_min": float(np.nanmin(ps_m)), "psnr_edge": f(ps_b)}


def _slug(cfg: str) -> str:
    return cfg.replace(" ", "").replace("+", "_").replace(",", "")


def _figure(out: Path, scene: str, runs: list[str], labels: list[str]) -> None:
    """OUT/render_quality_<scene>.png: the first frame of each run side by side, labelled (crops x2)."""
    import cv2

    tiles = []
    for run_name, label in zip(runs, labels):
        ims = _images(out, run_name, "rgb")
        if not ims:
            continue
        im = next(iter(ims.values()))
        if im.shape[0] <= 160:
            im = cv2.resize(im, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        im = im.copy()
        cv2.putText(im, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(im, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    cv2.imwrite(str(out / f"render_quality_{scene}.png"), np.concatenate(tiles, 1))


def quality_benchmark(out: Path, jobs: dict, cores: int, device: str, configs: list[str]) -> dict:
    """Throughput and image quality against the converged reference, per configuration and scene."""
    rows = {}
    aa = lambda c: QUALITY_CONFIGS[c].get("label_render") == "separate"  # noqa: E731
    for scene, base in jobs.items():
        for kind, ref_cfg in (("reference", REFERENCE), ("reference_aa", REFERENCE_AA)):
            ref = f"{scene}_{kind}"
            if not any(aa(c) == (kind == "reference_aa") for c in configs):
                continue
            if (out / ref / "train_pbr").is_dir():  # rendered by an earlier run into the same --out: reused
                print(f"  {scene:9s} {kind}: reusing {out / ref}")
                continue
            r = run(ref, base, ref_cfg, out, 1, cores, device)
            print(f"  {scene:9s} {kind} ({ref_cfg['samples']} spp, adaptive {ref_cfg['adaptive_threshold']}, filter "
                  f"{ref_cfg.get('filter_width', 0.01)} px): {1 / r['fps']:.1f} s per frame", flush=True)
        for cfg in configs:
            ref = f"{scene}_reference_aa" if aa(cfg) else f"{scene}_reference"
            name = f"{scene}_{_slug(cfg)}"
            if (out / name).exists():  # a timed run needs a fresh folder
                shutil.rmtree(out / name)
            r = run(name, base, QUALITY_CONFIGS[cfg], out, 1, cores, device)
            r.update(image_quality(out, name, ref))
            rows[(scene, cfg)] = r
            print(f"  {scene:9s} {cfg:22s} {1 / r['fps']:6.3f} s/frame (render {r['render_s']:.3f})  PSNR frame "
                  f"{r['psnr_frame']:5.2f} dB, masks {r['psnr_mask']:5.2f} (worst frame {r['psnr_mask_min']:5.2f}, "
                  f"2 px inside the silhouettes {r['psnr_edge']:5.2f}); "
                  f"SSIM {r['ssim_frame']:.4f} / {r['ssim_mask']:.4f}", flush=True)
        _figure(out, scene, [f"{scene}_reference"] + [f"{scene}_{_slug(c)}" for c in configs], ["reference"] + configs)
    print("\n| frame | configuration | s per labelled frame | PSNR frame / masks (dB) | SSIM frame / masks | "
          "speed vs blenderproc-style |\n|---|---|---|---|---|---|")
    for scene in jobs:
        b = rows.get((scene, "blenderproc"))
        for cfg in configs:
            r = rows[(scene, cfg)]
            sp = f"{r['fps'] / b['fps']:.1f}x" if b else "-"
            print(f"| {scene} | {cfg} | {1 / r['fps']:.3f} | {r['psnr_frame']:.1f} / {r['psnr_mask']:.1f} | "
                  f"{r['ssim_frame']:.3f} / {r['ssim_mask']:.3f} | {sp} |")
    return {f"{k[0]}/{k[1]}": v for k, v in rows.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crops", type=int, default=12, help="frames per crop run")
    ap.add_argument("--scenes", type=int, default=4, help="frames per 640x480 run")
    ap.add_argument("--repeats", type=int, default=2, help="interleaved repetitions (best counts)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda", "optix"))
    ap.add_argument("--quality", action="store_true",
                    help="image quality against a converged reference (1024 spp) instead of the speed runs")
    ap.add_argument("--configs", default=";".join(QUALITY_CONFIGS),
                    help=f"--quality: semicolon-separated configurations of {list(QUALITY_CONFIGS)}")
    ap.add_argument("--only", default=None, help="one scene: crop128 or scene640")
    ap.add_argument("--recipe", default="hdri", help="the scenes' recipe (texpose/render/blender_scenes/; plain: "
                    "a composited background colour)")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="texpose_bench_render_"))
    cores = len(os.sched_getaffinity(0))
    jobs = scene_jobs(out, a.crops, a.scenes, a.recipe)
    casters = {int(p.stem[4:]): MeshRaycaster(load_mesh(p)) for p in sorted((LMO / "models").glob("obj_*.ply"))}
    print(f"render benchmark: {cores} cores, device {a.device}, outputs in {out}")
    if a.only:
        jobs = {a.only: jobs[a.only]}
    if a.quality:
        rows = quality_benchmark(out, jobs, cores, a.device, a.configs.split(";"))
        (out / "render_quality.json").write_text(json.dumps(rows, indent=2))
        return 0
    rows = {}
    configs = [("ours", OURS, 1, cores), ("blenderproc", BPROC, 1, cores)]
    if cores >= 2:
        configs.append(("ours x2", OURS, 2, max(1, cores // 2)))
    for scene, base in jobs.items():
        # configurations interleaved, `repeats` times; the best run of each counts (least disturbed
        # by other load on a shared machine)
        for rep in range(a.repeats):
            for cfg, render, shards, threads in configs:
                name = f"{scene}_{cfg.replace(' ', '')}_{rep}"
                r = run(name, base, render, out, shards, threads, a.device)
                r.update(accuracy(out, name, casters))
                print(f"  {scene:9s} {cfg:12s} run {rep}: {r['fps']:7.3f} frames/s  ({1 / r['fps']:.3f} s/frame: "
                      f"render {r['render_s']:.3f}, EXR read {r['blender_io_s']:.3f}, labels {r['labels_s']:.3f}, "
                      f"write {r['write_s']:.3f}; start-up {r['setup_s']:.1f} s + first frame "
                      f"{r['first_frame_s']:.1f} s)  IoU min {r['iou_min']:.4f}, centroid max "
                      f"{r['centroid_px_max']:.3f} px, depth median {r['depth_mm_median']:.3f} mm, reproj max "
                      f"{r['reproj_px_max']:.3f} px", flush=True)
                if (scene, cfg) not in rows or r["fps"] > rows[(scene, cfg)]["fps"]:
                    rows[(scene, cfg)] = r
    print("best runs and ratios (ours / blenderproc-style, same scene, same run):")
    for scene in jobs:
        b = rows[(scene, "blenderproc")]["fps"]
        for cfg in ("ours", "ours x2"):
            if (scene, cfg) in rows:
                r = rows[(scene, cfg)]
                print(f"  {scene:9s} {cfg:8s} {r['fps']:7.3f} frames/s ({1 / r['fps']:.3f} s per labelled frame) vs "
                      f"{b:7.3f} ({1 / b:.3f} s): {r['fps'] / b:6.2f}x")
    (out / "render_benchmark.json").write_text(json.dumps({f"{k[0]}/{k[1]}": v for k, v in rows.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
