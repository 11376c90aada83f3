"""Render quality: the worker's Open Image Denoise filter, quality presets, labels untouched by denoising."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texpose.render.accuracy import chunk_accuracy
from texpose.render.spec import JobError, job_from_dict, quality_settings

REPO = Path(__file__).resolve().parents[2]


def test_quality_presets_expand_under_explicit_keys(gen_mesh_path):
    d = {"objects": [{"path": str(gen_mesh_path), "obj_id": 1}], "out_dir": "o"}
    job = job_from_dict({**d, "render": {"quality": "clean"}}).validate()
    assert (job.render.samples, job.render.denoise, job.render.denoise_quality) == (8, "oidn", "fast")
    job = job_from_dict({**d, "render.quality": "high", "render.samples": 64}).validate()
    assert (job.render.samples, job.render.denoise, job.render.denoise_quality) == (64, "oidn", "balanced")
    assert job_from_dict(d).render.denoise == quality_settings("fast")["denoise"] == "none"  # the defaults
    with pytest.raises(JobError, match=r"render\.quality: 'ultra' not in"):
        job_from_dict({**d, "render": {"quality": "ultra"}})
    with pytest.raises(JobError, match=r"render\.denoise_quality"):
        job_from_dict({**d, "render": {"denoise_quality": "slow"}}).validate()


def _denoiser_script(code: str) -> str:
    """bpy only in texpose/render/blender: the denoiser runs in a subprocess, as in a worker."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_oidn_denoiser_removes_noise_and_keeps_edges():
    out = _denoiser_script("""
import numpy as np
from texpose.render.blender.oidn import Denoiser, DenoiserError
rng = np.random.default_rng(0)
y, x = np.mgrid[0:96, 0:128] / 96.0
clean = np.stack([0.2 + 0.5 * x, 0.3 + 0.2 * y, np.where(x > 0.6, 0.8, 0.1)], -1).astype(np.float32)
albedo = clean.copy()
normal = np.zeros_like(clean); normal[..., 2] = 1.0
noisy = (clean * rng.gamma(4.0, 0.25, clean.shape)).astype(np.float32)  # Monte-Carlo-like speckle
d = Denoiser("fast", threads=1)
den = d.denoise(noisy, albedo, normal)
psnr = lambda a: -10 * np.log10(((a - clean) ** 2).mean())
small = d.denoise(noisy[:32, :48], albedo[:32, :48], normal[:32, :48])  # a new size: a new filter
d.close()
try:
    Denoiser("ultra")
    print("no error")
except DenoiserError as e:
    print("error", e)
import json
print(json.dumps({"in": psnr(noisy), "out": psnr(den), "small": small.shape,
                  "right": float(np.abs(den[:, 80:] - clean[:, 80:]).mean())}))
""")
    lines = out.strip().splitlines()
    assert lines[-2].startswith("error denoise quality 'ultra'")
    r = json.loads(lines[-1])
    assert r["out"] > r["in"] + 10, r  # speckle gone
    assert r["small"] == [32, 48, 3]
    assert r["right"] < 0.03, r  # the flat right half (past the edge at x = 0.6) restored


def test_exact_background_is_kept_and_never_blended_into_the_silhouette():
    """denoise_world keep: the world's exact pixels come back untouched, and the surface's hard edge
    pixels are not pulled towards the background (as the whole-image filter pulls them)."""
    out = _denoiser_script("""
import json
import numpy as np
from texpose.render.blender.oidn import Denoiser, extend_surfaces
rng = np.random.default_rng(0)
yy, xx = np.mgrid[0:96, 0:128]
obj = (yy - 48) ** 2 + (xx - 64) ** 2 < 30 ** 2                      # a point-sampled disc: hard edge
clean = np.where(obj[..., None], np.float32([0.6, 0.5, 0.4]), np.float32([0.02, 0.05, 0.9])).astype(np.float32)
albedo = clean.copy()
normal = np.zeros_like(clean); normal[..., 2] = 1.0
noisy = np.where(obj[..., None], clean * rng.gamma(4.0, 0.25, clean.shape), clean).astype(np.float32)
world = ~obj
filled, fa, fn = extend_surfaces(world, noisy, albedo, normal)
d = Denoiser("fast", threads=1)
keep, whole = d.denoise(noisy, albedo, normal, world), d.denoise(noisy, albedo, normal)
d.close()
ring = obj & ~((yy - 48) ** 2 + (xx - 64) ** 2 < 28 ** 2)           # the 2 px inside the silhouette
err = lambda a, m: float(np.abs(a[m] - clean[m]).mean())
print(json.dumps({"world_exact": bool(np.array_equal(keep[world], noisy[world])),
                  "filled_inside_same": bool(np.array_equal(filled[obj], noisy[obj])),
                  # the guides continue the disc (its albedo, nearest), the colour its local mean
                  "filled_from_object": bool(np.allclose(fa[world], [0.6, 0.5, 0.4]) and
                                             np.abs(filled[world] - [0.6, 0.5, 0.4]).max() < 0.15),
                  "ring_keep": err(keep, ring), "ring_whole": err(whole, ring),
                  "world_whole": err(whole, world & (np.abs(yy - 48) < 40))}))
""")
    r = json.loads(out.strip().splitlines()[-1])
    assert r["world_exact"] and r["filled_inside_same"] and r["filled_from_object"], r
    assert r["ring_keep"] < r["ring_whole"], r  # the edge pixels no longer take the background's blue


@pytest.mark.blender
def test_denoised_render_keeps_exact_labels(tiny_job, lmo_root):
    """The denoiser touches the beauty pass only: masks, depth and xyz are the undenoised job's, exactly."""
    from texpose.data.io import read_image
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.render.runner import run_job

    duck = lmo_root / "models" / "obj_000009.ply"
    objs = [{"path": str(duck), "obj_id": 9}]
    outs = {}
    for dn in ("none", "oidn"):
        d = tiny_job(objs, num_frames=2, name=dn, recipe={"name": "hdri"},
                     render={"samples": 2, "threads": 1, "denoise": dn})
        outs[dn] = run_job(job_from_dict(d).validate(), progress=False) / "train_pbr" / "000000"
    _check = chunk_accuracy(outs["oidn"], {9: MeshRaycaster(load_mesh(duck))})
    assert _check.iou_min >= 0.995 and _check.depth_mm_median <= 0.5, _check
    for sub, name in (("mask_visib", "000000_000000.png"), ("depth", "000000.png"), ("mask", "000001_000000.png")):
        a, b = read_image(outs["none"] / sub / name), read_image(outs["oidn"] / sub / name)
        assert np.array_equal(a, b), sub
    # 2 spp grain: the denoised object is smoother (less high-frequency energy) but the same colour; over
    # both frames, so that one frame's noise pattern (its Cycles seed) does not decide
    hf_a, hf_b = [], []
    for f in ("000000", "000001"):
        a = read_image(outs["none"] / "rgb" / f"{f}.png").astype(float)
        b = read_image(outs["oidn"] / "rgb" / f"{f}.png").astype(float)
        m = read_image(outs["none"] / "mask_visib" / f"{f}_000000.png") > 0
        world = read_image(outs["none"] / "depth" / f"{f}.png") == 0  # no surface: the HDRI through the pixel centre
        assert world.any() and not np.array_equal(a[world], b[world])  # denoise_world auto, world seen: filtered
        pair = m[:, 1:] & m[:, :-1]
        hf_a.append(np.abs(np.diff(a, axis=1))[pair].sum())
        hf_b.append(np.abs(np.diff(b, axis=1))[pair].sum())
        assert abs(a[m].mean() - b[m].mean()) < 12
    print(f"high-frequency energy in the objects: {sum(hf_a):.0f} -> {sum(hf_b):.0f} denoised")
    assert sum(hf_b) < 0.7 * sum(hf_a), (hf_a, hf_b)


@pytest.mark.blender
def test_denoiser_leaves_a_composited_background_exact(tiny_job, lmo_root):
    """A background composited after the filter (transparent film: plain, images): denoise_world auto keeps
    the pixels that hit nothing out of the filter, so the background is exactly the undenoised one and the
    film's black is not blended into the silhouette (the edge pixels are not darker than without the filter)."""
    from texpose.data.io import read_image
    from texpose.render.runner import run_job

    objs = [{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}]
    outs = {}
    for name, render in (("none", {}), ("auto", {"denoise": "oidn"}), ("filter", {"denoise": "oidn", "denoise_world": "filter"})):
        d = tiny_job(objs, num_frames=1, name=f"plain_{name}", recipe={"name": "plain"},
                     render={"samples": 2, "threads": 1, **render})
        outs[name] = run_job(job_from_dict(d).validate(), progress=False) / "train_pbr" / "000000"
    rgb = {k: read_image(v / "rgb" / "000000.png").astype(float) for k, v in outs.items()}
    world = read_image(outs["none"] / "depth" / "000000.png") == 0
    m = read_image(outs["none"] / "mask_visib" / "000000_000000.png") > 0
    assert world.any() and m.any()
    assert np.array_equal(rgb["auto"][world], rgb["none"][world])
    assert not np.array_equal(rgb["filter"][world], rgb["none"][world])  # the whole-image filter: a halo
    ring = m & ~_erode(m)
    edge = {k: v[ring].mean() for k, v in rgb.items()}
    assert abs(edge["auto"] - edge["none"]) < abs(edge["filter"] - edge["none"]) + 1.0, edge


def _erode(m: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
