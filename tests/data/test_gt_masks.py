"""GT masks and scene_gt_info computed by ray casting, checked against BOP's own numbers for LM-O."""
import numpy as np

from texpose.data.gt_masks import amodal_bbox, compute_image_masks, compute_scene_masks
from texpose.geometry import MeshRaycaster, load_mesh


def _casters(lmo):
    return {o: MeshRaycaster(load_mesh(lmo.model_path(o))) for o in lmo.models_info}


def test_projected_boxes_match_bbox_obj_every_instance(lmo, lmo_scene):
    """Every LM-O instance: the model's box at the GT pose agrees with bbox_obj within 2 px per side."""
    casters = _casters(lmo)
    worst = 0
    n = 0
    for im in lmo_scene.image_ids:
        K = lmo_scene.camera(im).cam_K
        for g, info in zip(lmo_scene.gt[im], lmo_scene.gt_info[im]):
            x, y, w, h = amodal_bbox(casters[g.obj_id], g.T_m2c, K, 480, 640)
            X, Y, W, H = info.bbox_obj
            n += 1
            if X == -1:  # BOP marks objects entirely outside the image with -1s
                assert x >= 640 or y >= 480 or x + w <= 0 or y + h <= 0
                continue
            err = max(abs(x - X), abs(y - Y), abs(x + w - X - W), abs(y + h - Y - H))
            worst = max(worst, err)
    assert n == 1016
    assert worst <= 2, worst


def test_visible_masks_agree_with_px_count_visib(lmo, lmo_scene):
    """z-buffered visible masks vs BOP's px_count_visib (which also sees the unannotated benchvise).

    Where BOP says an instance is almost fully visible (visib_fract >= 0.95), no unannotated
    object occludes it and the counts must agree closely. Everywhere, the 8-model z-buffer can
    only over-estimate visibility (the benchvise hides more), up to the rendering difference.
    """
    casters = _casters(lmo)
    rel_full, rel_all, over = [], [], []
    for im in lmo_scene.image_ids[::3]:
        gts, infos = lmo_scene.gt[im], lmo_scene.gt_info[im]
        res = compute_image_masks(casters, [g.obj_id for g in gts], [g.T_m2c for g in gts],
                                  lmo_scene.camera(im).cam_K, 480, 640)
        for r, info in zip(res, infos):
            rel_all.append(abs(r.info.px_count_all - info.px_count_all) / info.px_count_all)
            over.append(r.info.px_count_visib >= 0.97 * info.px_count_visib)
            if info.visib_fract >= 0.95:
                rel_full.append(abs(r.info.px_count_visib - info.px_count_visib) / info.px_count_visib)
    print(f"px_count_all median rel. diff {np.median(rel_all):.4f}; fully visible instances: "
          f"n={len(rel_full)} median rel. diff of px_count_visib {np.median(rel_full):.4f}; "
          f"ours >= 0.97 BOP in {np.mean(over):.3f} of instances")
    assert np.median(rel_all) < 0.01
    assert len(rel_full) > 20 and np.median(rel_full) < 0.02 and np.percentile(rel_full, 90) < 0.05
    assert np.mean(over) > 0.95


def test_compute_scene_masks_writes_bop_layout(lmo, lmo_scene, tmp_path):
    ims = lmo_scene.image_ids[:2]
    infos = compute_scene_masks(lmo, lmo_scene, tmp_path, im_ids=ims, progress=False)
    from texpose.data import read_mask, read_scene_gt_info

    back = read_scene_gt_info(tmp_path / "scene_gt_info.json")
    assert back == infos
    for im in ims:
        for k, info in enumerate(infos[im]):
            m = read_mask(tmp_path / "mask" / f"{im:06d}_{k:06d}.png")
            mv = read_mask(tmp_path / "mask_visib" / f"{im:06d}_{k:06d}.png")
            assert m.sum() == info.px_count_all and mv.sum() == info.px_count_visib
            assert (mv <= m).all()
