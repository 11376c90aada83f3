"""LM-O models at the ground-truth poses of real images line up with the photos."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from texpose.data.bop import read_scene_gt, read_scene_gt_info
from texpose.data.io import read_mask, read_rgb, write_image
from texpose.render.runner import run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender
IM_IDS = [3, 615, 1212]


def overlay(photo: np.ndarray, render: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """Photo with the render blended inside the masks and their outlines (H, W, 3)."""
    import cv2

    out = photo.astype(np.float32)
    union = np.any(masks, axis=0) if masks else np.zeros(photo.shape[:2], bool)
    out[union] = 0.45 * out[union] + 0.55 * render[union]
    out = out.astype(np.uint8)
    for m in masks:
        cnts, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, cnts, -1, (0, 255, 0), 1)
    return out


def render_lmo(lmo_root: Path, out: Path, im_ids=IM_IDS, samples: int = 1) -> Path:
    sc = lmo_root / "test" / "000002"
    objs = [{"path": str(p), "obj_id": int(p.stem[4:])} for p in sorted((lmo_root / "models").glob("obj_*.ply"))]
    job = job_from_dict({"objects": objs, "out_dir": str(out), "split": "test",
                         "pose": {"kind": "list", "scene_gt": str(sc / "scene_gt.json"),
                                  "scene_camera": str(sc / "scene_camera.json"), "im_ids": list(im_ids)},
                         "camera": {"width": 640, "height": 480}, "recipe": {"name": "black"},
                         "render": {"samples": samples, "threads": 1, "coords": False}})
    run_job(job.validate(), progress=False)
    return out / "test" / "000000"


def test_lmo_gt_boxes_match(lmo_root, tmp_path):
    chunk = render_lmo(lmo_root, tmp_path / "lmo")
    sc = lmo_root / "test" / "000002"
    ref = read_scene_gt_info(sc / "scene_gt_info.json")
    gt = read_scene_gt(sc / "scene_gt.json")
    ours = read_scene_gt_info(chunk / "scene_gt_info.json")
    assert sorted(ours) == IM_IDS
    n = 0
    for im in IM_IDS:
        assert len(ours[im]) == len(gt[im])
        for a, b in zip(ours[im], ref[im]):
            if b.bbox_obj[2] <= 0:
                continue
            assert np.abs(np.array(a.bbox_obj) - np.array(b.bbox_obj)).max() <= 2, (im, a.bbox_obj, b.bbox_obj)
            n += 1
    assert n >= 20
    # the renders cover the photographed objects: overlay for the eye, stored next to the test output
    tiles = []
    for im in IM_IDS:
        masks = [read_mask(chunk / "mask_visib" / f"{im:06d}_{k:06d}.png") for k in range(len(gt[im]))]
        tiles.append(overlay(read_rgb(sc / "rgb" / f"{im:06d}.png"), read_rgb(chunk / "rgb" / f"{im:06d}.png"),
                             masks))
    write_image(tmp_path / "render_lmo_overlay.png", np.concatenate(tiles, 1))
