import numpy as np
import pytest

from texpose.data.bop import GTPose, write_scene_gt
from texpose.data.io import DataError, write_image
from texpose.data.results import PoseEstimate, write_results
from texpose.geometry.camera import project_model
from texpose.geometry.raycast import MeshRaycaster
from texpose.texture.data import TextureDataset, find_mask, read_initial_poses, synthetic_views

from conftest import CAM_K


def test_crop_image_mask_rays_and_surfels_agree(scene):
    cad, real, imgs, T_gt, _ = scene
    caster = MeshRaycaster(cad)
    v = TextureDataset.make_view(0, imgs[0], CAM_K, T_gt[0], caster, None, crop_size=48, erode=1)
    # crop intrinsics: projecting with K_crop == projecting then applying the crop map
    pts = cad.vertices[::50]
    assert np.allclose(project_model(pts, T_gt[0], v.K_crop),
                       v.crop.apply_points(project_model(pts, T_gt[0], CAM_K)), atol=1e-6)
    # the CAD silhouette cast on K_crop equals the warped full-image silhouette (up to the rim)
    gb = caster.render(T_gt[0], v.K_crop, 48, 48)
    assert (gb.hit != v.mask).mean() < 0.03
    ds = TextureDataset([v], cad, caster, crop_size=48)
    rng = np.random.default_rng(0)
    for scale in (1.0, 0.3):
        b = ds.sample_patches(np.array([0]), 16, scale, rng, scale_max=scale)
        assert b.rays.o_m.shape == (256, 3) and b.rgb.shape == (1, 3, 16, 16)
        # surfel maps, rays and the resampled real image/mask are the same pixels
        hit = b.rays.hit.reshape(16, 16).numpy()
        assert np.array_equal(hit, b.mask_syn[0, 0].numpy() > 0.5)
        assert (hit != (b.mask[0, 0].numpy() > 0.5)).mean() < 0.1
        assert (hit & (b.mask[0, 0].numpy() > 0.5)).any()
        nocs = b.nocs[0].permute(1, 2, 0).numpy()
        assert (nocs[hit] >= -1e-6).all() and (nocs[hit] <= 1 + 1e-6).all() and (nocs[~hit] == 0).all()
        nrm = np.linalg.norm(b.normal[0].permute(1, 2, 0).numpy()[hit], axis=-1)
        assert np.allclose(nrm, 1.0, atol=1e-4)


def test_patch_colours_match_ray_cast_truth(scene):
    """A patch of the real crop at GT pose equals the true colours ray cast at K_patch."""
    cad, real, imgs, T_gt, _ = scene
    caster = MeshRaycaster(cad)
    v = TextureDataset.make_view(1, imgs[1], CAM_K, T_gt[1], caster, None, crop_size=64, erode=1)
    ds = TextureDataset([v], real, MeshRaycaster(real), crop_size=64)
    b = ds.sample_patches(np.array([0]), 16, 0.5, np.random.default_rng(1), scale_max=0.5)
    photo = b.rgb[0].permute(1, 2, 0).numpy()
    truth = b.rgb_syn[0].permute(1, 2, 0).numpy() * 0.9 + 0.05  # how conftest made the photos
    inner = (b.mask[0, 0].numpy() > 0.5)
    assert inner.sum() > 20
    assert np.abs(photo - truth)[inner].mean() < 0.03


def test_synthetic_views_labels(scene):
    cad = scene[0]
    pool = synthetic_views(cad, 3, 32, np.random.default_rng(0))
    h = pool.mask
    assert 0.1 < h.float().mean() < 0.9
    # depth of hit rays = the ray parameter of the surface point (unit-z directions)
    p = pool.rays.o_m[h] + pool.depth[h, None] * pool.rays.d_m[h]
    c = (cad.bbox_min + cad.bbox_max) / 2
    r = np.linalg.norm((p.numpy() - c) / np.array([40.0, 40.0, 32.0]), axis=1)
    assert np.allclose(r, 1.0, atol=0.02)  # on the ellipsoid
    assert (pool.rgb_valid <= pool.mask).all()


def test_read_initial_poses_json_csv_and_masks(tmp_path, scene):
    T = scene[3]
    write_scene_gt(tmp_path / "poses.json", {3: [GTPose(2, T[0]), GTPose(7, T[1])], 4: [GTPose(7, T[2])]})
    poses, idx = read_initial_poses(tmp_path / "poses.json", 7)
    assert sorted(poses) == [3, 4] and idx == {3: 1, 4: 0}
    assert np.allclose(poses[3], T[1], atol=1e-6)
    write_results(tmp_path / "est.csv", [PoseEstimate(1, 3, 7, 0.2, T[0]), PoseEstimate(1, 3, 7, 0.9, T[1]),
                                         PoseEstimate(2, 3, 7, 1.0, T[2])])
    poses, idx = read_initial_poses(tmp_path / "est.csv", 7, scene_id=1)
    assert list(poses) == [3] and np.allclose(poses[3], T[1], atol=1e-6) and idx == {}
    with pytest.raises(DataError, match="no pose of object 9"):
        read_initial_poses(tmp_path / "poses.json", 9)
    m = np.zeros((4, 5), np.uint8)
    m[1:3, 1:4] = 255
    write_image(tmp_path / "masks" / "000003_000001.png", m)
    assert find_mask(tmp_path / "masks", 3, 1).sum() == 6
    assert find_mask(tmp_path / "masks", 3).sum() == 6  # the only 000003_*.png
    with pytest.raises(DataError, match="no unambiguous mask for image 4"):
        find_mask(tmp_path / "masks", 4)


def test_synthetic_views_from_a_rendered_bop_scene(tmp_path, scene):
    """The alternative pretraining source: a synthetic BOP folder (rgb, depth, mask_visib, scene_gt)."""
    from texpose.data.bop import SceneCamera, write_scene_camera

    cad, _, _, T_gt, _ = scene
    caster = MeshRaycaster(cad)
    from conftest import IMG_H, IMG_W
    sc = tmp_path / "000000"
    write_scene_camera(sc / "scene_camera.json", {0: SceneCamera(CAM_K, 1.0)})
    write_scene_gt(sc / "scene_gt.json", {0: [GTPose(3, T_gt[0])]})
    gb = caster.render(T_gt[0], CAM_K, IMG_H, IMG_W)
    write_image(sc / "rgb" / "000000.png", (gb.color * 255).astype(np.uint8))
    write_image(sc / "depth" / "000000.png", np.round(gb.depth).astype(np.uint16))
    write_image(sc / "mask_visib" / "000000_000000.png", gb.hit.astype(np.uint8) * 255)
    from texpose.texture.data import synthetic_views_from_bop
    pool = synthetic_views_from_bop(sc, 3, crop_size=32, mesh=cad)
    h = pool.mask
    assert h.any() and (~h).any()
    # labelled depth is the surface point along each ray (to the 1 mm PNG quantisation)
    p = pool.rays.o_m[h] + pool.depth[h, None] * pool.rays.d_m[h]
    c = (cad.bbox_min + cad.bbox_max) / 2
    r = np.linalg.norm((p.numpy() - c) / np.array([40.0, 40.0, 32.0]), axis=1)
    assert np.median(np.abs(r - 1.0)) < 0.03
    with pytest.raises(DataError, match="no visible instance of object 4"):
        synthetic_views_from_bop(sc, 4, crop_size=32, mesh=cad)


def test_full_resolution_pixels_are_mask_pixels_with_their_colours(scene):
    cad, _, imgs, T_gt, _ = scene
    caster = MeshRaycaster(cad)
    v = TextureDataset.make_view(0, imgs[0], CAM_K, T_gt[0], caster, None, crop_size=48)
    ds = TextureDataset([v], cad, caster, crop_size=48)
    rays, rgb, view = ds.sample_pixels(np.array([0, 0]), 100, np.random.default_rng(0))
    assert len(rays) == 200 and rgb.shape == (200, 3) and (view == 0).all()
    # each ray passes through a mask pixel centre of the crop: project a point on it
    p = (rays.o_m + 300.0 * rays.d_m).numpy()
    uv = np.rint(project_model(p, T_gt[0], v.K_crop)).astype(int)
    assert v.mask[uv[:, 1], uv[:, 0]].all()
    assert np.allclose(v.rgb[uv[:, 1], uv[:, 0]], rgb.numpy())
