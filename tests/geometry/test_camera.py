import cv2
import numpy as np

from texpose.geometry import ZoomCrop, backproject, crop_from_bbox, make_K, pixel_rays, project, project_model
from texpose.geometry import make_T, random_rotations

K = make_K(572.4114, 573.57043, 325.2611, 242.04899)


def test_project_backproject_roundtrip(rng):
    depth = rng.uniform(300, 1500, size=(48, 64))
    P = backproject(depth, K).reshape(-1, 3)
    uv = project(P, K)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    assert np.allclose(uv, np.c_[u.ravel(), v.ravel()], atol=1e-9)


def test_pixel_rays_hit_pixel_centres(rng):
    T = make_T(random_rotations(rng, 1)[0], [10, 20, 700])
    o, d = pixel_rays(K, 6, 8, T)
    pts_m = o + 500 * d  # depth 500 along the camera z (unit-z directions)
    uv = project_model(pts_m, T, K)
    u, v = np.meshgrid(np.arange(8), np.arange(6))
    assert np.allclose(uv, np.c_[u.ravel(), v.ravel()], atol=1e-7)
    z = (pts_m @ T[:3, :3].T + T[:3, 3])[:, 2]
    assert np.allclose(z, 500)


def test_crop_intrinsics_match_projection_then_crop(rng):
    pts = np.c_[rng.uniform(-100, 100, (500, 2)), rng.uniform(500, 1500, 500)]
    for center, scale, S in [((300.3, 211.7), 97.4, 128), ((12.0, 470.2), 301.0, 64), ((325, 242), 40.0, 256)]:
        crop = ZoomCrop(center, scale, S)
        a = project(pts, crop.K(K))
        b = crop.apply_points(project(pts, K))
        assert np.abs(a - b).max() < 1e-6
    # the crop square's continuous corners map to the crop image's corners
    crop = ZoomCrop((100.0, 50.0), 20.0, 10)
    corners = crop.apply_points(np.array([[90.0, 40.0], [110.0, 60.0]]))
    assert np.allclose(corners, [[-0.5, -0.5], [9.5, 9.5]])


def test_crop_warp_matches_crop_map():
    # a single bright pixel lands where the crop map says (nearest interpolation, integer scale)
    img = np.zeros((100, 120), np.uint8)
    img[37, 58] = 255
    crop = ZoomCrop((60.5, 40.5), 32.0, 64)  # factor 2
    out = crop.warp(img, interpolation=cv2.INTER_LINEAR)
    ys, xs = np.nonzero(out > 0)
    c = crop.apply_points(np.array([[58.0, 37.0]]))[0]
    w = out[ys, xs].astype(float)
    # OpenCV interpolates with 1/32-pixel fixed-point weights
    assert np.allclose([np.average(xs, weights=w), np.average(ys, weights=w)], c, atol=0.04)


def test_crop_from_bbox_centre_and_scale():
    c = crop_from_bbox([10, 20, 30, 10], 128)
    assert c.center == (10 + 14.5, 20 + 4.5) and c.scale == 45.0
