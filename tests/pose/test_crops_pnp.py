"""Crop geometry and label exactness; PnP on exact maps."""
import numpy as np

from texpose.geometry.camera import ZoomCrop, project
from texpose.geometry.raycast import MeshRaycaster
from texpose.eval.pose_metrics import add_error
from texpose.pose.crops import (NocsBox, input_and_output_crops, jitter_bbox, paste_mask, warp_mask,
                                xyz_targets)
from texpose.pose.pnp import PnPConfig, pose_from_maps, solve_pnp
from texpose.pose.synth import projected_bbox, render_crop, sample_pose, synth_crops

from .conftest import TINY_HW, TINY_K, tiny_synth_config


def _posed(mesh, rng, n):
    cfg = tiny_synth_config()
    return [sample_pose(rng, cfg) for _ in range(n)]


def test_xyz_targets_reproject_onto_their_pixel_centres(textured_mesh):
    """Model points of the output grid project, through the crop intrinsics, exactly onto
    their own pixel centres; through the image camera, onto the crop map's image points."""
    caster = MeshRaycaster(textured_mesh)
    box = NocsBox.from_bounds(textured_mesh.bbox_min, textured_mesh.bbox_max)
    rng = np.random.default_rng(0)
    worst = 0.0
    for T in _posed(textured_mesh, rng, 5):
        bbox = jitter_bbox(projected_bbox(textured_mesh, T, TINY_K), rng)
        c_in, c_out = input_and_output_crops(bbox, 64)
        hit, nocs = xyz_targets(caster, T, TINY_K, c_out, box)
        assert hit.sum() > 50
        vv, uu = np.nonzero(hit)
        pts = box.to_model(nocs[vv, uu])
        uv = project(pts @ T[:3, :3].T + T[:3, 3], c_out.K(TINY_K))
        worst = max(worst, np.abs(uv - np.stack([uu, vv], 1)).max())
        # the output grid's pixel centre (i, j) sits at input-crop coordinates 2 i + 0.5
        uv_in = project(pts @ T[:3, :3].T + T[:3, 3], c_in.K(TINY_K))
        assert np.abs(uv_in - (2 * np.stack([uu, vv], 1) + 0.5)).max() < 0.1
        # NOCS stays in the unit cube
        assert nocs[hit].min() >= 0 and nocs[hit].max() <= 1
    assert worst < 0.1


def test_nocs_box_roundtrip(textured_mesh):
    box = NocsBox.from_bounds(textured_mesh.bbox_min, textured_mesh.bbox_max)
    v = textured_mesh.vertices
    assert np.allclose(box.to_model(box.to_nocs(v)), v)
    assert np.allclose(box.to_nocs(v), textured_mesh.nocs(v))


def test_jitter_bbox_bounds_and_determinism():
    rng = np.random.default_rng(3)
    boxes = np.stack([jitter_bbox([100, 50, 40, 20], rng, 0.25, 0.25) for _ in range(500)])
    c = boxes[:, :2] + (boxes[:, 2:] - 1) / 2
    assert np.abs(c[:, 0] - 119.5).max() <= 0.25 * 40 + 1e-9 and np.abs(c[:, 1] - 59.5).max() <= 0.25 * 20 + 1e-9
    s = boxes[:, 2] / 40
    assert s.min() >= 0.75 - 1e-9 and s.max() <= 1.25 + 1e-9 and s.std() > 0.1
    assert np.allclose(boxes[:, 2] / boxes[:, 3], 2.0)
    a = jitter_bbox([1, 2, 3, 4], np.random.default_rng(5))
    b = jitter_bbox([1, 2, 3, 4], np.random.default_rng(5))
    assert np.array_equal(a, b)


def test_paste_mask_inverts_warp():
    H, W = TINY_HW
    m = np.zeros((H, W), bool)
    m[30:80, 40:110] = True
    crop = ZoomCrop((75.0, 55.0), 90.0, 45)
    back = paste_mask(warp_mask(m, crop), crop, H, W)
    iou = (back & m).sum() / (back | m).sum()
    assert iou > 0.93


def test_pnp_on_exact_maps_recovers_the_pose(textured_mesh):
    """Exact xyz + mask maps -> RANSAC-EPnP + LM: ADD < 1 % of the diameter, in image
    coordinates (predict's path) and in crop coordinates."""
    caster = MeshRaycaster(textured_mesh)
    box = NocsBox.from_bounds(textured_mesh.bbox_min, textured_mesh.bbox_max)
    rng = np.random.default_rng(1)
    d = textured_mesh.diameter
    for T in _posed(textured_mesh, rng, 6):
        bbox = projected_bbox(textured_mesh, T, TINY_K)
        _, c_out = input_and_output_crops(bbox, 64)
        hit, nocs = xyz_targets(caster, T, TINY_K, c_out, box)
        r = pose_from_maps(nocs, hit.astype(float), c_out, TINY_K, box)
        assert r.T_m2c is not None and r.n_inliers >= 0.95 * r.n_points
        assert add_error(r.T_m2c, T, textured_mesh.vertices)[0] < 0.01 * d
        assert 0.9 < r.score <= 1.0


def test_pnp_survives_outliers(textured_mesh):
    rng = np.random.default_rng(2)
    T = _posed(textured_mesh, rng, 1)[0]
    pts = textured_mesh.vertices[rng.choice(len(textured_mesh.vertices), 400)]
    uv = project(pts @ T[:3, :3].T + T[:3, 3], TINY_K)
    bad = rng.random(400) < 0.3
    uv[bad] += rng.uniform(-40, 40, (bad.sum(), 2))
    r = solve_pnp(pts, uv, TINY_K, PnPConfig())
    assert r.T_m2c is not None
    assert add_error(r.T_m2c, T, textured_mesh.vertices)[0] < 0.01 * textured_mesh.diameter
    assert r.n_inliers < 0.8 * 400
    assert solve_pnp(pts[:4], uv[:4], TINY_K).T_m2c is None  # too few points: a clear failure


def test_synth_crops_labels(textured_mesh):
    """Ray-cast crops: shapes, occluders cut only the visible mask, fg covers the object."""
    rng = np.random.default_rng(4)
    bank = synth_crops(textured_mesh, 12, 32, rng, tiny_synth_config(), progress=False)
    assert bank.rgb.shape == (12, 32, 32, 3) and bank.xyz.shape == (12, 16, 16, 3)
    assert (bank.mask_visib <= bank.mask).all()
    assert bank.mask.sum() > 0 and bank.mask_visib.sum() < bank.mask.sum()  # some occlusion (p = 0.5)
    assert (bank.xyz[~bank.mask] == 0).all()
    # the object's crop colour comes from the model; background is black until augmented
    assert (bank.rgb[bank.fg == 0] == 0).all() and bank.fg.dtype == np.uint8
    up = bank.mask.repeat(2, 1).repeat(2, 2)  # the amodal mask on the input grid
    assert (bank.fg[up] > 0).mean() > 0.95
    again = synth_crops(textured_mesh, 12, 32, np.random.default_rng(4), tiny_synth_config(), progress=False)
    assert np.array_equal(bank.rgb, again.rgb) and np.array_equal(bank.xyz, again.xyz)


def test_render_crop_rejects_nothing_silently(textured_mesh):
    """A box far outside the image still gives well-formed (empty) labels."""
    caster = MeshRaycaster(textured_mesh)
    box = NocsBox.from_bounds(textured_mesh.bbox_min, textured_mesh.bbox_max)
    T = _posed(textured_mesh, np.random.default_rng(0), 1)[0]
    rec = render_crop(caster, T, TINY_K, [5000, 5000, 20, 20], 32, box, np.random.default_rng(0),
                      tiny_synth_config())
    assert rec["mask"].sum() == 0 and rec["rgb"].shape == (32, 32, 3)
