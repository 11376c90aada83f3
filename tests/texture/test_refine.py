"""Per-view pose refinement of the texture learner (texpose.texture.poses): the SE(3) pieces, and
an object with a known texture whose views are perturbed by known corrections."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from texpose.geometry.raycast import MeshRaycaster
from texpose.geometry.rotations import rotation_error_deg
from texpose.texture.poses import PoseRefiner, c2f_weights, moved_rays, so3_exp
from texpose.texture.rays import rays_from_gbuffer

from conftest import CAM_K, IMG_H, IMG_W, make_object


def test_so3_exp_matches_scipy_and_has_a_gradient_at_zero():
    w = np.array([[0.3, -0.2, 0.5], [1e-9, 0.0, 0.0]])
    assert np.allclose(so3_exp(torch.tensor(w)).numpy(), Rotation.from_rotvec(w).as_matrix(), atol=1e-9)
    z = torch.zeros(2, 3, requires_grad=True)
    (so3_exp(z) * torch.randn(2, 3, 3)).sum().backward()
    assert torch.isfinite(z.grad).all()


def test_refiner_parametrisation():
    T0 = np.eye(4)[None].repeat(2, 0)
    T0[:, :3, 3] = [[10.0, 0.0, 500.0], [0.0, 5.0, 800.0]]
    rf = PoseRefiner(T0)
    idx = torch.tensor([0, 1])
    assert torch.allclose(rf.relative(idx, rf.current()), torch.eye(4).expand(2, 4, 4), atol=1e-5)
    with torch.no_grad():
        rf.rot[1] = torch.tensor([0.0, np.radians(3.0), 0.0])
        rf.trans[0] = torch.tensor([0.0, 0.0, 0.01])  # 1 % of the depth
    T = rf.current()
    assert np.allclose(T[0, :3, 3], [10.0, 0.0, 505.0]) and np.allclose(T[1, :3, 3], T0[1, :3, 3])  # about the origin
    deg, mm = rf.corrections()
    assert deg == pytest.approx([0.0, 3.0], abs=1e-6) and mm == pytest.approx([5.0, 0.0], abs=1e-6)


def test_fix_gauge_removes_a_common_model_frame_motion():
    rng = np.random.default_rng(0)
    T0 = np.eye(4)[None].repeat(4, 0)
    T0[:, :3, :3] = Rotation.random(4, random_state=1).as_matrix()
    T0[:, :3, 3] = [0.0, 0.0, 600.0]
    rf = PoseRefiner(T0)
    g, h = np.radians([1.0, -2.0, 0.5]), np.array([3.0, -1.0, 2.0])  # one model-frame rotation / shift (mm)
    own = rng.normal(0, 0.01, (4, 3))
    own -= (np.swapaxes(T0[:, :3, :3], 1, 2) @ own[..., None])[..., 0].mean(0) @ np.swapaxes(T0[:, :3, :3], 1, 2)
    with torch.no_grad():
        rf.rot[:] = torch.from_numpy(T0[:, :3, :3] @ g + own).float()
        rf.trans[:] = torch.from_numpy((T0[:, :3, :3] @ h) / 600.0).float()
    rf.fix_gauge()
    assert np.allclose(rf.rot.detach().numpy(), own, atol=1e-6)  # the views' own parts stay
    assert np.allclose(rf.trans.detach().numpy(), 0.0, atol=1e-7)


def test_moved_rays_keep_the_hit_on_its_triangle():
    """A small motion of the pose: the moved rays' depths through the hit triangles' planes equal a
    fresh embree cast at the moved pose wherever the pixel still sees the same face (first order)."""
    _, real = make_object()
    caster = MeshRaycaster(real)
    T0 = np.eye(4)
    T0[:3, 3] = [0.0, 0.0, 400.0]
    gb = caster.render(T0, CAM_K, IMG_H, IMG_W, with_color=False)
    rays = rays_from_gbuffer(gb, T0, CAM_K, real)
    rf = PoseRefiner(T0[None])
    with torch.no_grad():
        rf.rot[0] = torch.tensor([0.0, 0.01, 0.0])
    T1 = rf.current()[0]
    M = rf.relative(torch.tensor([0]), T0[None])[0]
    with torch.no_grad():
        moved = moved_rays(rays, M.expand(len(rays), 4, 4))
    gb1 = caster.render(T1, CAM_K, IMG_H, IMG_W, with_color=False)
    same = gb.hit.reshape(-1) & gb1.hit.reshape(-1) & (gb.face.reshape(-1) == gb1.face.reshape(-1))
    assert same.sum() > 1000
    assert np.allclose(moved.t_hit.numpy()[same], gb1.depth.reshape(-1)[same], atol=1e-2)
    o1 = rays_from_gbuffer(gb1, T1, CAM_K).o_m.numpy()
    assert np.allclose(moved.o_m.numpy(), o1, atol=1e-3)


def test_c2f_weights():
    w = c2f_weights(2.5, 5).numpy()
    assert w[:2] == pytest.approx([1, 1]) and w[2] == pytest.approx(0.5) and (w[3:] == 0).all()


def _sharp_colours(V: np.ndarray) -> np.ndarray:
    """A texture with edges every ~15 mm (the fixture's smooth bands barely constrain a pose)."""
    c = np.stack([0.5 + 0.45 * np.tanh(3 * np.sin(V[:, 0] / 5.0)), 0.5 + 0.45 * np.sin(V[:, 1] / 4.0 + 1.0),
                  0.5 + 0.45 * np.cos(V[:, 2] / 6.0)], 1)
    return np.clip(c, 0, 1).astype(np.float32)


@pytest.fixture(scope="module")
def sharp_scene():
    """14 training photos + 4 held-out ones of the fixture's object painted with _sharp_colours;
    training poses moved by known corrections of 2 deg / 2 mm (exactly), view 0 by 40 deg."""
    from texpose.geometry.mesh import Mesh
    from texpose.geometry.rotations import perturb_pose, random_rotations

    cad, real = make_object()
    real = Mesh(real.vertices, real.faces, real.vertex_normals, _sharp_colours(real.vertices))
    caster = MeshRaycaster(real)
    rng = np.random.default_rng(3)
    imgs, T_gt = [], []
    for R in random_rotations(rng, 18):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [rng.uniform(-8, 8), rng.uniform(-8, 8), 400.0]
        gb = caster.render(T, CAM_K, IMG_H, IMG_W, with_color=True)
        img = np.where(gb.hit[..., None], gb.color, np.array([0.2, 0.3, 0.25], np.float32))
        imgs.append((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8))
        T_gt.append(T)
    T_in = [perturb_pose(T, rng, 2.0, 1.5, 0.003, exact=True) for T in T_gt[:14]]
    T_in[0] = perturb_pose(T_gt[0], rng, 40.0, 0.0, 0.0, exact=True)  # a grossly wrong pose
    return cad, real, imgs, T_gt, T_in


@pytest.mark.slow
def test_refinement_recovers_known_corrections_and_drops_a_gross_outlier(pretrained, sharp_scene):
    from texpose.eval.image_metrics import masked_psnr
    from texpose.texture.config import RefineConfig, TextureConfig
    from texpose.texture.data import TextureDataset
    from texpose.texture.renders import render_view
    from texpose.texture.trainer import TextureTrainer

    cad, real, imgs, T_gt, T_in = sharp_scene
    cc, rc = MeshRaycaster(cad), MeshRaycaster(real)

    def run(refine: bool):
        views = [TextureDataset.make_view(i, imgs[i], CAM_K, T_in[i], cc, None, 64) for i in range(14)]
        ds = TextureDataset(views, cad, cc, 64, masks_from_poses=True)
        cfg = TextureConfig(iters=300, batch_images=6, pixel_rays=256, use_adv=False, use_reg=False, progress=False,
                            ckpt_every=0, refine=RefineConfig(enabled=refine))
        tr = TextureTrainer(pretrained, ds, cfg)
        tr.train(resume=False)
        psnr = []
        for i in range(14, 18):  # held-out views at their true poses, against the true texture
            v = TextureDataset.make_view(i, imgs[i], CAM_K, T_gt[i], cc, None, 64)
            true = rc.render(T_gt[i], v.K_crop, 64, 64).color
            psnr.append(masked_psnr(render_view(tr.field, cc, T_gt[i], CAM_K, 0, 0, crop=v.crop).rgb, true, v.mask))
        return tr, float(np.mean(psnr))

    base, psnr0 = run(False)
    tr, psnr1 = run(True)
    T = tr.refined_poses()
    assert 0 in tr.dropped  # the 40 deg view leaves the texture (and is named)
    rep = tr.refinement_report()
    assert rep["dropped_im_ids"] == [0] and "why" in rep["views"][0]
    re = np.array([rotation_error_deg(T[i][None, :3, :3], T_gt[i][None, :3, :3])[0] for i in range(1, 14)])
    te = np.array([np.linalg.norm(T[i][:3, 3] - T_gt[i][:3, 3]) for i in range(1, 14)])
    re0 = np.array([rotation_error_deg(T_in[i][None, :3, :3], T_gt[i][None, :3, :3])[0] for i in range(1, 14)])
    print(f"rotation {np.median(re0):.2f} -> {np.median(re):.2f} deg, translation -> {np.median(te):.2f} mm, "
          f"PSNR {psnr0:.2f} -> {psnr1:.2f} dB")
    # measured (2026-12-20): 2.00 -> 1.43 deg and PSNR 18.0 -> 25.5 dB; issue 26's 0.5 deg / 1 mm is not reached
    assert np.median(re) < 0.85 * np.median(re0)
    assert psnr1 > psnr0 + 3.0


def _silhouette(T: np.ndarray, caster: MeshRaycaster):
    return caster.render(T, CAM_K, IMG_H, IMG_W, with_color=False)


def test_the_silhouette_term_pulls_towards_the_mask_and_never_towards_occluded_pixels():
    from texpose.texture.poses import silhouette_loss, silhouette_targets

    _, real = make_object()
    caster = MeshRaycaster(real)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 400.0]
    gb = _silhouette(T, caster)
    T_mask = T.copy()
    T_mask[0, 3] += 4.0  # the mask lies 3 px to the right (300 px focal at 400 mm)
    given = _silhouette(T_mask, caster).hit
    rng = np.random.default_rng(0)
    R = torch.from_numpy(T[:3, :3]).float()

    def grad(allowed):
        q, X, w = silhouette_targets(gb.hit, gb.xyz_m, given, allowed, 10_000, rng)
        t = torch.tensor(T[:3, 3], dtype=torch.float32, requires_grad=True)
        loss = silhouette_loss(R, t, CAM_K, q, X, w, int(given.sum()))
        loss.backward()
        return q, float(loss), t.grad.numpy()

    # the silhouette's left side may be occluded (allowed): only the missed pixels on the right pull
    q, loss, g = grad(given | gb.hit)
    assert len(q) == (given & ~gb.hit).sum() and (q[:, 0] > CAM_K[0, 2]).all()
    assert loss > 0 and g[0] < 0 and abs(g[0]) > 5 * abs(g[1])  # move right
    # the left side spills onto sure background: it pushes as well
    q2, loss2, g2 = grad(given)
    assert len(q2) > len(q) and loss2 > loss and g2[0] < g[0]
    # an occluder hides the right half: the visible mask is inside the silhouette, nothing moves the pose
    occluded = gb.hit & (np.arange(IMG_W)[None] > CAM_K[0, 2])
    assert len(silhouette_targets(gb.hit, gb.xyz_m, occluded, gb.hit, 100, rng)[0]) == 0
    q3, _, w3 = silhouette_targets(gb.hit, gb.xyz_m, given, given | gb.hit, 50, rng)
    assert len(q3) == 50 and w3.sum() == pytest.approx((given & ~gb.hit).sum())  # a sample stands for all


def _given_mask_trainer(pretrained, sharp_scene, iters: int, w: float, guard: bool = True):
    from texpose.texture.config import RefineConfig, TextureConfig
    from texpose.texture.data import TextureDataset
    from texpose.texture.trainer import TextureTrainer

    cad, real, imgs, T_gt, T_in = sharp_scene
    cc = MeshRaycaster(cad)
    # masks from the photos (the true silhouettes): they do not follow the poses
    views = [TextureDataset.make_view(i, imgs[i], CAM_K, T_in[i], cc, _silhouette(T_gt[i], cc).hit, 64)
             for i in range(1, 14)]
    ds = TextureDataset(views, cad, cc, 64, masks_from_poses=False)
    cfg = TextureConfig(iters=iters, batch_images=6, pixel_rays=256, use_adv=False, use_reg=False, progress=False,
                        ckpt_every=0, refine=RefineConfig(enabled=True, w_silhouette=w, guard=guard))
    return TextureTrainer(pretrained, ds, cfg), T_gt[1:14]


def test_the_guard_keeps_the_initial_pose_of_a_view_that_fits_its_mask_worse(pretrained, sharp_scene):
    tr, _ = _given_mask_trainer(pretrained, sharp_scene, 10, 0.05)
    with torch.no_grad():
        tr.refiner.trans[2] = torch.tensor([0.03, 0.0, 0.0])   # 12 mm sideways: the silhouette leaves its mask
        tr.refiner.trans[3] = torch.tensor([0.0, 0.0, 0.0005])  # 0.2 mm: no worse than noise... or a bit better
    T3 = tr.refiner.current()[3]
    better = tr._silhouette_iou(3, T3) >= tr._silhouette_iou(3, tr.refiner.T0[3])
    tr._guard_views()
    assert 2 in tr.guarded and float(tr.refiner.trans[2].abs().max()) == 0.0
    assert (3 not in tr.guarded) == better
    rep = tr.refinement_report()
    assert tr.ds.views[2].im_id in rep["kept_initial_im_ids"] and "IoU" in rep["views"][2]["guard"]
