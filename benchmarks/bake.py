"""Seconds to unwrap and bake a 1024^2 atlas for each LM-O model, split into
clean / unwrap / rasterise / query / fill / export (goal: < 15 s each on 2 cores),
and the fidelity of the bake: PSNR of the baked mesh (ray cast, texture lookup)
against the field itself at the same surface points, at LM-O GT poses (640x480);
with --blender also of the exported OBJ rendered by Blender (Cycles, texture as
emission, one ray per pixel centre; texpose.render.blender.emission_render) at one GT pose.

The field is a cheap stand-in for the learned one: a positional-encoding MLP with
random weights (10 xyz frequencies, damped so the colour varies on a mm scale,
3 x 64, sigmoid; torch) or an analytic colour.

    python benchmarks/bake.py [--resolution 1024] [--field mlp|analytic] [--threads N]
                              [--objects 1,5,9] [--out results.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from texpose.bake import BakeConfig, bake_field  # noqa: E402
from texpose.geometry.mesh import load_mesh  # noqa: E402
from texpose.runinfo import set_threads  # noqa: E402

LMO = ROOT / ".." / "shared" / "data" / "lmo"


def analytic_field(points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
    return 0.5 + 0.35 * np.sin(points_m / np.array([11.0, 13.0, 17.0]) + np.array([0.0, 1.0, 2.0]))


class MLPField:
    """Random PE-MLP radiance, about the cost of a small static head per point."""

    def __init__(self, seed: int = 0, n_freq: int = 10, width: int = 64, scale_mm: float = 100.0):
        import torch

        g = torch.Generator().manual_seed(seed)
        self.torch, self.n_freq, self.scale = torch, n_freq, scale_mm
        dims = [3 + 6 * n_freq + 3, width, width, width, 3]
        self.layers = [(torch.randn(a, b, generator=g) / np.sqrt(a), torch.zeros(b)) for a, b in zip(dims, dims[1:])]

    def __call__(self, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray:
        torch = self.torch
        with torch.inference_mode():
            x = torch.from_numpy(np.asarray(points_m, np.float32)) / self.scale
            f = 2.0 ** torch.arange(self.n_freq, dtype=torch.float32) * np.pi
            xf = x[:, :, None] * f
            damp = 2.0 ** -torch.arange(self.n_freq, dtype=torch.float32)  # fine detail weak, as in a trained field
            h = torch.cat([x, (torch.sin(xf) * damp).reshape(len(x), -1), (torch.cos(xf) * damp).reshape(len(x), -1), torch.from_numpy(np.asarray(normals_m, np.float32))], 1)
            for k, (W, b) in enumerate(self.layers):
                h = h @ W + b
                h = torch.relu(h) if k < len(self.layers) - 1 else torch.sigmoid(h)
            return h.numpy()


def psnr_vs_field(baked_mesh, field, views, max_views: int = 3) -> float:
    """Masked PSNR (dB) of the baked texture against the field at the ray-cast
    surface points of a few views (no shading: a pure bake-fidelity measure)."""
    from texpose.geometry.raycast import MeshRaycaster

    caster = MeshRaycaster(baked_mesh)
    err, n = 0.0, 0
    for T, K in views[:max_views]:
        gb = caster.render(T, K, 480, 640, with_color=True)
        hit = gb.hit
        nrm_m = gb.normal_c[hit] @ T[:3, :3]  # camera -> model frame
        ref = np.clip(field(gb.xyz_m[hit], nrm_m), 0, 1)
        err += float(((gb.color[hit] - ref) ** 2).sum())
        n += ref.size
    return float(10 * np.log10(1.0 / max(err / max(n, 1), 1e-12)))


def blender_render(obj_path: Path, T, K, H: int, W: int) -> np.ndarray:
    """RGBA uint8 (H, W, 4): Blender (Cycles, texture as emission, one ray per pixel
    centre: texpose.render.blender.emission_render) of the OBJ at T_m2c / cam_K."""
    import subprocess

    import cv2

    pose = obj_path.parent / "pose.npz"
    np.savez(pose, T_m2c=T, cam_K=K, height=H, width=W)
    png = obj_path.parent / "render.png"
    proc = subprocess.run([sys.executable, "-m", "texpose.render.blender.emission_render", str(obj_path), str(pose),
                           str(png)], capture_output=True, text=True, timeout=600, cwd=str(ROOT))
    if proc.returncode != 0:
        raise RuntimeError(f"Blender render of {obj_path} failed: {proc.stderr[-1000:]}")
    return cv2.cvtColor(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)


def blender_psnr(obj_path: Path, mesh, field, T, K, H: int = 480, W: int = 640) -> float:
    """Masked PSNR of Blender's render of the OBJ against the field at the ray-cast
    surface points (mask eroded 1 px: silhouette pixels mix with the background)."""
    import cv2

    from texpose.geometry.raycast import MeshRaycaster

    img = blender_render(obj_path, T, K, H, W)
    gb = MeshRaycaster(mesh).render(T, K, H, W, with_color=False)
    inner = cv2.erode(gb.hit.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & (img[..., 3] > 250)
    nrm_m = gb.normal_c[inner] @ T[:3, :3]
    ref = np.clip(field(gb.xyz_m[inner], nrm_m), 0, 1)
    return float(10 * np.log10(1.0 / max(float(np.mean((img[..., :3][inner] / 255.0 - ref) ** 2)), 1e-12)))


def gt_views(data: Path, obj_id: int, n: int = 3):
    from texpose.data.bop import BopDataset

    scene = BopDataset(data).scene(2)
    out = []
    for im_id in scene.image_ids:
        for g in scene.gt[im_id]:
            if g.obj_id == obj_id:
                out.append((g.T_m2c, scene.camera(im_id).cam_K))
    return out[:: max(len(out) // n, 1)][:n]


def _cpu_s() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=1024, help="atlas side in texels (default 1024)")
    ap.add_argument("--supersample", type=int, default=2, help="texel supersampling per axis (default 2)")
    ap.add_argument("--supersample-mode", choices=("full", "edges"), default=BakeConfig.supersample_mode,
                    help="query every sub-texel (full) or only at chart borders (edges)")
    ap.add_argument("--field", choices=("mlp", "analytic"), default="mlp", help="stand-in field (default mlp)")
    ap.add_argument("--threads", type=int, default=None, help="torch/OpenCV threads (default: all cores)")
    ap.add_argument("--objects", default="1,5,6,8,9,10,11,12", help="LM-O object ids (default all 8)")
    ap.add_argument("--data", type=Path, default=LMO, help="BOP dataset root with models/ (default ../shared/data/lmo)")
    ap.add_argument("--blender", action="store_true", help="also render the OBJ in Blender and compare")
    ap.add_argument("--out", type=Path, default=None, help="write the timings as JSON here")
    args = ap.parse_args(argv)
    n = set_threads(args.threads)
    field = MLPField() if args.field == "mlp" else analytic_field
    cfg = BakeConfig(resolution=args.resolution, supersample=args.supersample,
                     supersample_mode=args.supersample_mode, progress=False)
    keys = ("clean", "unwrap", "rasterise", "coverage", "query", "fill", "export", "total")
    rows = []
    print(f"# {args.resolution}^2 atlas, {args.supersample}x supersampling ({args.supersample_mode}), {args.field} field,"
          f" {n} threads; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; seconds (wall) except cpu_s"
          f" (process + xatlas child CPU time)")
    print(f"{'obj':>4} {'faces':>6} {'charts':>6} {'tries':>5} " + " ".join(f"{k:>9}" for k in keys) + "    cpu_s  queried  PSNR(dB) Blender(dB)")
    for oid in [int(x) for x in args.objects.split(",")]:
        mesh = load_mesh(args.data / "models" / f"obj_{oid:06d}.ply")
        with tempfile.TemporaryDirectory() as out:
            t0, c0 = time.perf_counter(), _cpu_s()
            res = bake_field(mesh, field, cfg, out, oid)
            wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
            views = gt_views(args.data, oid)
            psnr = psnr_vs_field(res.baked.textured.to_mesh(), field, views)
            psnr_b = blender_psnr(Path(out) / f"obj_{oid:06d}.obj", mesh, field, *views[0]) if args.blender \
                else float("nan")
        t = res.timings
        rows.append({"obj_id": oid, "faces": len(mesh.faces), "wall_s": wall, "cpu_s": cpu, "psnr_vs_field_db": psnr, "blender_psnr_db": psnr_b, **t, **{
            k: res.stats[k] for k in ("charts", "unwrap_attempts", "chart_texels", "queried_points")}})
        print(f"{oid:>4} {len(mesh.faces):>6} {res.stats['charts']:>6} {res.stats['unwrap_attempts']:>5} "
              + " ".join(f"{t[k]:>9.2f}" for k in keys)
              + f" {cpu:>8.2f}  {res.stats['queried_points']:>7}  {psnr:8.2f} {psnr_b:11.2f}",
              flush=True)
    tot = np.array([r["total"] for r in rows])
    print(f"# total wall seconds: mean {tot.mean():.2f}, max {tot.max():.2f}; goal < 15 s each: "
          f"{'met' if tot.max() < 15 else 'NOT met'} ({(tot < 15).sum()}/{len(tot)})")
    if args.out:
        args.out.write_text(json.dumps({"resolution": args.resolution, "field": args.field, "threads": n,
                                        "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
