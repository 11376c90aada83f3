"""Rendered labels equal independent ray casting (Blender runs in a worker process)."""
from __future__ import annotations

import numpy as np
import pytest

from texpose.data.bop import BopDataset
from texpose.data.io import read_exr, read_mask, read_rgb
from texpose.geometry.mesh import load_mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.render.accuracy import chunk_accuracy
from texpose.render.runner import run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender


def _check(acc):
    assert acc.n_instances >= 3
    assert acc.iou_min >= 0.995, acc
    assert acc.centroid_px_max <= 0.1, acc
    assert acc.depth_mm_median <= 0.5, acc
    assert acc.depth_png_mm_median <= 0.5, acc
    assert acc.reproj_px_max < 0.5, acc
    assert acc.amodal_iou_min >= 0.995, acc  # mask/ is ray cast by design: a file-consistency check


def test_labels_generated_and_lmo_models(tiny_job, gen_mesh_path, lmo_root):
    """Two objects per frame (a generated mesh and the LM-O duck), fx != fy, full frames:
    visible masks (z-buffered), depth, xyz reprojection."""
    duck = lmo_root / "models" / "obj_000009.ply"
    d = tiny_job([{"path": str(gen_mesh_path), "obj_id": 100}, {"path": str(duck), "obj_id": 9}],
                 num_frames=4, pose={"random": {"distance_mm": [300.0, 400.0], "objects_per_frame": 2,
                                                "scatter_mm": 60.0, "spacing": 0.8}})
    out = run_job(job_from_dict(d).validate(), progress=False)
    casters = {100: MeshRaycaster(load_mesh(gen_mesh_path)), 9: MeshRaycaster(load_mesh(duck))}
    chunk = out / "train_pbr" / "000000"
    _check(chunk_accuracy(chunk, casters))
    ex = read_exr(chunk / "coords" / "000000.exr")
    n = np.stack([ex["normal.x"], ex["normal.y"], ex["normal.z"]], -1)
    hit = ex["inst"] >= 0
    assert np.allclose(np.linalg.norm(n[hit], axis=-1), 1.0, atol=1e-3)
    assert (n[hit][:, 2] < 0.2).mean() > 0.95  # normals face the camera (-z in OpenCV)
    nocs = np.stack([ex["nocs.r"], ex["nocs.g"], ex["nocs.b"]], -1)[hit]
    assert nocs.min() >= -1e-3 and nocs.max() <= 1 + 1e-3
    rgb = read_rgb(chunk / "rgb" / "000000.png")
    m = read_mask(chunk / "mask_visib" / "000000_000000.png")
    # background black; a pixel centre within ~0.005 px of a silhouette may mix (width-0.01 filter)
    assert (rgb[~hit].max(-1) > 40).sum() <= 3 and rgb[m].mean() > 30  # black recipe: object lit, background black


def test_labels_crops_supersampled(tiny_job, lmo_root):
    """Zoomed 64x64 crops rendered 3x supersampled: exact labels, anti-aliased colour."""
    duck = lmo_root / "models" / "obj_000009.ply"
    d = tiny_job([{"path": str(duck), "obj_id": 9}], num_frames=3,
                 crop={"enabled": True, "size": 64, "scale_jitter": 0.2, "shift_jitter": 0.1},
                 render={"samples": 1, "supersample": 3, "threads": 1})
    out = run_job(job_from_dict(d).validate(), progress=False)
    chunk = out / "train_pbr" / "000000"
    _check(chunk_accuracy(chunk, {9: MeshRaycaster(load_mesh(duck))}))
    # a BopDataset opens the crop render: camera.json has the crop size, cam_K is per image
    ds = BopDataset(out)
    assert (ds.camera.width, ds.camera.height, ds.camera.has_K) == (64, 64, False)
    sc = ds.scene(0, "train_pbr")
    assert len(sc.image_ids) == 3 and sc.rgb(sc.image_ids[0]).shape == (64, 64, 3)
    rgb = read_rgb(chunk / "rgb" / "000001.png").astype(int)
    m = read_mask(chunk / "mask_visib" / "000001_000000.png")
    edge = m ^ np.roll(m, 1, axis=1)
    # box-filtered edges: intermediate values along the silhouette
    vals = rgb[edge].max(-1)
    assert ((vals > 15) & (vals < 150)).any()
