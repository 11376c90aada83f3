"""Ray-cast training crops look like photos of the object: lit from the camera's side (Lambert's
law on a sphere), anti-aliased by area sampling, and a photo cropped through the prediction path
(prefiltered) agrees with the crop rendered directly at the silhouette."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from texpose.geometry.camera import ZoomCrop, crop_from_bbox, make_K
from texpose.geometry.conventions import make_T
from texpose.geometry.mesh import Mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.pose.crops import NocsBox
from texpose.pose.synth import (SynthConfig, box_down, camera_side_light, lambert, projected_bbox, render_crop,
                                supersample_K)

K = make_K(572.4114, 573.57043, 325.2611, 242.04899)


def _sphere(radius=50.0, stripes: float = 0.0) -> Mesh:
    """An icosphere (mm) with its exact normals; grey, or with colour stripes ``stripes`` mm apart."""
    s = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    V = np.asarray(s.vertices)
    col = np.full((len(V), 3), 0.8, np.float32)
    if stripes:
        col = (0.5 + 0.4 * np.stack([np.sin(V[:, 0] / stripes), np.cos(V[:, 1] / stripes),
                                     np.sin((V[:, 0] + V[:, 2]) / stripes)], 1)).astype(np.float32)
    return Mesh(vertices=V, faces=np.asarray(s.faces), vertex_normals=V / radius, vertex_colors=col)


def test_camera_side_light_gives_the_analytic_lambert_term_on_a_sphere():
    """A sphere in front of the camera lit from the camera's side: the shading is n . l of the
    analytic sphere normal at each pixel's ray hit, and its mean is far from 0 (the sign bug
    made it ~0.03: the camera-facing half was shaded as if lit from behind)."""
    r, c = 50.0, np.array([0.0, 0.0, 800.0])
    caster = MeshRaycaster(_sphere(r))
    gb = caster.render(make_T(np.eye(3), c), K, 480, 640)
    rng = np.random.default_rng(0)
    means = []
    for _ in range(20):
        light = camera_side_light(rng)
        assert light[2] < 0 and np.isclose(np.linalg.norm(light), 1.0)
        got = lambert(gb.normal_c[gb.hit], light)
        # analytic: the ray through the pixel centre meets the exact sphere at p, normal (p - c) / r
        v, u = np.nonzero(gb.hit)
        d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], 1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        b = d @ c
        disc = np.sqrt(np.maximum(b * b - (c @ c - r * r), 0))
        p = d * (b - disc)[:, None]
        want = np.clip(((p - c) / r) @ light, 0, 1)
        inner = disc > 0.2 * r  # away from the rim, where the faceted mesh and the sphere differ most
        assert np.abs(got - want)[inner].max() < 0.02
        means.append(got.mean())
    assert np.mean(means) > 0.4


def test_box_down_and_supersample_K_tile_the_pixels():
    """The ss x ss sub-pixels of pixel (u, v) average to it, and their rays are centred on it."""
    ss = 3
    Kss = supersample_K(K, ss)
    # the sub-pixel grid's centre of block (u, v) projects where pixel (u, v) does on the coarse grid
    X = np.array([[10.0, -20.0, 700.0]])
    uv = (X @ K.T)[:, :2] / 700.0
    uv_ss = (X @ Kss.T)[:, :2] / 700.0
    assert np.allclose(uv_ss, ss * uv + (ss - 1) / 2)
    a = np.arange(36, dtype=float).reshape(6, 6)
    assert np.allclose(box_down(a, ss), [[a[:3, :3].mean(), a[:3, 3:].mean()], [a[3:, :3].mean(), a[3:, 3:].mean()]])


def _photo_and_direct(caster, T, S, ss_photo=4):
    """A 'photo' (the object area-sampled at ss_photo^2 rays per image pixel, on black) cropped through
    the prediction path, and the same crop rendered directly with SynthConfig's supersampling."""
    gb = caster.render(T, supersample_K(K, ss_photo), 480 * ss_photo, 640 * ss_photo, with_color=True)
    cover = box_down(gb.hit.astype(float), ss_photo)
    photo = (box_down(np.where(gb.hit[..., None], gb.color, 0.0), ss_photo) * 255).astype(np.float32)
    bbox = projected_bbox(caster.mesh, T, K)
    crop = crop_from_bbox(bbox, S, 1.5)
    cfg = SynthConfig(p_occluder=0.0, ambient=(1.0, 1.0), tint=0.0, supersample=4)
    box = NocsBox.from_bounds(caster.mesh.bbox_min, caster.mesh.bbox_max)
    rec = render_crop(caster, T, K, bbox, S, box, np.random.default_rng(0), cfg)
    return photo, cover, crop, rec


@pytest.mark.parametrize("radius,depth", [(60.0, 900.0), (100.0, 800.0)])
def test_photo_path_crop_agrees_with_the_direct_render_at_the_silhouette(radius, depth):
    """The silhouette of a photo cropped with the prefilter lies within 0.25 crop pixels of the one
    rendered straight into the crop (mean displacement = coverage difference / perimeter), and the
    prefilter brings the crop closer to the direct render than plain bilinear sampling does."""
    caster = MeshRaycaster(_sphere(radius, stripes=6.0))
    T = make_T(np.eye(3), np.array([30.0, -20.0, depth]))
    S = 64
    photo, cover, crop, rec = _photo_and_direct(caster, T, S)
    assert crop.scale / S > 1.8  # the crop shrinks the photo (LM-O's can and driller: 2.6 and 3.1 x at 64 px)
    direct_a = rec["fg"] / 255.0
    aa_a = crop.warp(cover.astype(np.float32), antialias=True)
    plain_a = crop.warp(cover.astype(np.float32))
    edge = (direct_a > 0.02) & (direct_a < 0.98)
    perimeter = max(edge.sum(), 1)
    shift = abs(aa_a.sum() - direct_a.sum()) / perimeter
    assert shift < 0.25
    direct_rgb = rec["rgb"].astype(np.float32) * direct_a[..., None]
    aa = crop.warp(photo, antialias=True)
    plain = crop.warp(photo)

    def psnr(x):
        return 10 * np.log10(255.0 ** 2 / np.mean((x - direct_rgb) ** 2))

    print(f"k {crop.scale / S:.2f}: edge shift {shift:.3f} px, PSNR prefiltered {psnr(aa):.1f} dB, "
          f"bilinear {psnr(plain):.1f} dB")
    assert psnr(aa) > psnr(plain) + 1.0 and psnr(aa) > 28.0
    assert np.abs(aa_a - direct_a).mean() < np.abs(plain_a - direct_a).mean()


def test_prefilter_only_when_the_crop_shrinks():
    assert ZoomCrop((100.0, 100.0), 64.0, 64).prefilter_sigma() == 0.0
    assert ZoomCrop((100.0, 100.0), 32.0, 64).prefilter_sigma() == 0.0
    k = 3.0
    assert np.isclose(ZoomCrop((100.0, 100.0), 64.0 * k, 64).prefilter_sigma(), np.sqrt((k * k - 1) / 12))
    img = (np.random.default_rng(0).uniform(0, 255, (120, 160, 3))).astype(np.uint8)
    c = ZoomCrop((80.0, 60.0), 40.0, 64)
    assert np.array_equal(c.warp(img, antialias=True), c.warp(img))


def test_render_crop_coverage_is_soft_at_the_silhouette():
    caster = MeshRaycaster(_sphere(40.0))
    T = make_T(np.eye(3), np.array([0.0, 0.0, 1000.0]))
    box = NocsBox.from_bounds(caster.mesh.bbox_min, caster.mesh.bbox_max)
    bbox = projected_bbox(caster.mesh, T, K)
    rec = render_crop(caster, T, K, bbox, 64, box, np.random.default_rng(0), SynthConfig(p_occluder=0.0))
    fg = rec["fg"]
    assert fg.dtype == np.uint8 and fg.max() == 255 and fg.min() == 0
    assert ((fg > 0) & (fg < 255)).sum() > 20  # partly covered pixels along the rim
    point = render_crop(caster, T, K, bbox, 64, box, np.random.default_rng(0),
                        SynthConfig(p_occluder=0.0, supersample=1))["fg"]
    assert set(np.unique(point)) <= {0, 255}


def test_glossy_crops_add_a_highlight_and_plain_ones_keep_their_draws():
    """p_specular: a Blinn-Phong highlight brightens the sphere where n is the half vector's direction; with
    the defaults the crops (and the generator's draws) are those of before the option."""
    caster = MeshRaycaster(_sphere(40.0))
    T = make_T(np.eye(3), np.array([0.0, 0.0, 1000.0]))
    box = NocsBox.from_bounds(caster.mesh.bbox_min, caster.mesh.bbox_max)
    bbox = projected_bbox(caster.mesh, T, K)
    plain_cfg = SynthConfig(p_occluder=0.0)

    def crop(cfg, seed=3):
        rng = np.random.default_rng(seed)
        return render_crop(caster, T, K, bbox, 64, box, rng, cfg)["rgb"].astype(float), rng.uniform()

    plain, after_plain = crop(plain_cfg)
    glossy, _ = crop(SynthConfig(p_occluder=0.0, p_specular=1.0, specular=(0.8, 0.8), shininess=(30.0, 30.0)))
    gain = (glossy - plain).mean(-1)
    lit = gain[plain.mean(-1) > 0]
    assert gain.min() >= -1 and lit.max() > 15  # a highlight (clipped at white), nowhere darker
    assert (lit > 5).mean() < 0.3                # and a small one (exponent 30)
    jit, _ = crop(SynthConfig(p_occluder=0.0, object_jitter=0.3))
    assert np.abs(jit - plain).max() > 5
    again, after_again = crop(SynthConfig(p_occluder=0.0, p_specular=0.0, object_jitter=0.0))
    assert np.array_equal(again, plain) and after_again == after_plain
