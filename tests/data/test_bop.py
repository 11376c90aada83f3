import json

import numpy as np
import pytest

from texpose.data import (BopDataset, DataError, GTPose, PoseEstimate, SceneCamera, read_json, read_results,
                          read_scene_camera, read_scene_gt, write_camera, write_models_info,
                          write_results, write_scene_camera, write_scene_gt, write_scene_gt_info)
from texpose.data.io import atomic_path, read_rgb, write_image


def test_read_lmo(lmo, lmo_scene):
    assert lmo.camera.width == 640 and lmo.camera.fx == pytest.approx(572.4114)
    assert set(lmo.models_info) == {1, 5, 6, 8, 9, 10, 11, 12}
    assert lmo.models_info[10].is_symmetric and not lmo.models_info[9].is_symmetric
    assert len(lmo_scene.image_ids) == 134
    im = lmo_scene.image_ids[0]
    assert lmo_scene.rgb(im).shape == (480, 640, 3)
    assert {g.obj_id for g in lmo_scene.gt[im]} <= set(lmo.models_info)
    assert len(lmo_scene.gt_info[im]) == len(lmo_scene.gt[im])
    assert len(lmo.targets()) > 0


def test_bop_write_read_identical(lmo, lmo_scene, tmp_path):
    root = tmp_path / "ds"
    scene_dir = root / "test" / "000002"
    ims = lmo_scene.image_ids[:4]
    write_camera(root / "camera.json", lmo.camera)
    write_models_info(root / "models" / "models_info.json", lmo.models_info)
    write_scene_camera(scene_dir / "scene_camera.json", {i: lmo_scene.cameras[i] for i in ims})
    write_scene_gt(scene_dir / "scene_gt.json", {i: lmo_scene.gt[i] for i in ims})
    write_scene_gt_info(scene_dir / "scene_gt_info.json", {i: lmo_scene.gt_info[i] for i in ims})
    for i in ims:
        write_image(scene_dir / "rgb" / f"{i:06d}.png", lmo_scene.rgb(i))
    ds = BopDataset(root)
    sc = ds.scene(2)
    assert ds.camera == lmo.camera
    for k, a in lmo.models_info.items():
        b = ds.models_info[k]
        assert b.diameter == a.diameter and np.array_equal(b.min_xyz, a.min_xyz)
        assert all(np.array_equal(x, y) for x, y in zip(a.symmetries_discrete, b.symmetries_discrete))
    for i in ims:
        assert np.array_equal(sc.cameras[i].cam_K, lmo_scene.cameras[i].cam_K)
        for a, b in zip(lmo_scene.gt[i], sc.gt[i]):
            assert a.obj_id == b.obj_id and np.array_equal(a.T_m2c, b.T_m2c)
        assert sc.gt_info[i] == lmo_scene.gt_info[i]
        assert np.array_equal(sc.rgb(i), lmo_scene.rgb(i))
    # the JSON itself is identical too (same keys and numbers)
    src = read_json(lmo_scene.path / "scene_gt.json")
    dst = read_json(scene_dir / "scene_gt.json")
    for i in ims:
        assert src[str(i)] == dst[str(i)]


def test_results_csv_roundtrip(rng, tmp_path):
    from texpose.geometry import make_T, random_rotations

    ests = [PoseEstimate(2, i, o, float(rng.uniform()), make_T(random_rotations(rng, 1)[0], rng.normal(size=3) * 500),
                         float(rng.uniform())) for i in range(5) for o in (1, 5)]
    p = tmp_path / "r.csv"
    write_results(p, ests)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = read_results(p)
    assert len(back) == len(ests)
    for a, b in zip(ests, back):
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time) == (b.scene_id, b.im_id, b.obj_id, b.score, b.time)
        assert np.array_equal(a.T_m2c, b.T_m2c)


def test_bad_inputs_named(tmp_path, lmo_scene):
    p = tmp_path / "scene_gt.json"
    p.write_text('{"3": [ {"cam_R_m2c": [1,0,0, 0,1,0, 0,0,1], ')
    with pytest.raises(DataError, match=r"scene_gt.json: malformed JSON"):
        read_scene_gt(p)
    p.write_text(json.dumps({"3": [{"cam_R_m2c": [2, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 1], "obj_id": 1}]}))
    with pytest.raises(DataError, match="image 3 instance 0: cam_R_m2c is not a rotation"):
        read_scene_gt(p)
    p.write_text(json.dumps({"3": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "obj_id": 1}]}))
    with pytest.raises(DataError, match="missing cam_t_m2c"):
        read_scene_gt(p)
    with pytest.raises(DataError, match="file not found"):
        read_scene_camera(tmp_path / "nope.json")
    # image id without camera
    sd = tmp_path / "test" / "000001"
    sd.mkdir(parents=True)
    write_scene_camera(sd / "scene_camera.json", {1: SceneCamera(np.eye(3))})
    write_scene_gt(sd / "scene_gt.json", {1: [GTPose(1, np.eye(4))], 7: [GTPose(1, np.eye(4))]})
    with pytest.raises(DataError, match=r"image ids \[7\] have no camera"):
        _ = BopDataset(tmp_path).scene(1).gt
    # unreadable image
    (sd / "rgb").mkdir()
    (sd / "rgb" / "000001.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="000001.png: unreadable image"):
        BopDataset(tmp_path).scene(1).rgb(1)
    with pytest.raises(DataError, match="model of object 3 not found"):
        BopDataset(tmp_path).model_path(3)
    bad = tmp_path / "r.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0\n")
    with pytest.raises(DataError, match="line 2"):
        read_results(bad)


def test_atomic_write_leaves_nothing_on_crash(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]
    img = (np.arange(12, dtype=np.uint8).reshape(2, 2, 3))
    write_image(tmp_path / "a.png", img)
    assert np.array_equal(read_rgb(tmp_path / "a.png"), img)


def test_depth_png_roundtrip(tmp_path):
    from texpose.data import BopDataset, SceneCamera, write_depth, write_scene_camera

    sd = tmp_path / "test" / "000001"
    write_scene_camera(sd / "scene_camera.json", {0: SceneCamera(np.eye(3), depth_scale=0.1)})
    d = np.array([[0.0, 523.4], [1200.0, 6000.3]])
    write_depth(sd / "depth" / "000000.png", d, depth_scale=0.1)
    back = BopDataset(tmp_path).scene(1).depth_mm(0)
    assert np.abs(back - d).max() <= 0.05 + 1e-9
    with pytest.raises(DataError, match="does not fit uint16"):
        write_depth(tmp_path / "x.png", np.array([[70000.0]]), 1.0)


def test_atomic_files_get_umask_mode(tmp_path):
    import os
    import stat

    from texpose.data import write_json

    write_json(tmp_path / "x.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "x.json").stat().st_mode) == 0o666 & ~umask


def test_camera_json_without_intrinsics(tmp_path):
    """Zoomed crop renders keep cam_K per image only: camera.json has the size, not fx..cy."""
    from texpose.data import read_camera
    from texpose.pose.run import synth_config_for

    p = tmp_path / "camera.json"
    p.write_text(json.dumps({"width": 128, "height": 128, "depth_scale": 0.1, "note": "zoomed crops"}))
    cam = read_camera(p)
    assert (cam.width, cam.height, cam.depth_scale, cam.has_K) == (128, 128, 0.1, False)
    with pytest.raises(DataError, match="no fx/fy/cx/cy"):
        _ = cam.K
    write_camera(p, cam)
    assert read_camera(p) == cam and "fx" not in read_json(p)
    sd = tmp_path / "train_pbr" / "000000"
    write_scene_camera(sd / "scene_camera.json", {0: SceneCamera(np.diag([300.0, 300.0, 1.0]))})
    ds = BopDataset(tmp_path)
    assert ds.camera == cam and ds.scene(0, "train_pbr").camera(0).cam_K[0, 0] == 300.0
    from texpose.pose.synth import SynthConfig

    assert synth_config_for(ds) == SynthConfig()  # no full-image camera: the defaults
    # some intrinsics but not all: named
    p.write_text(json.dumps({"width": 64, "height": 64, "fx": 500.0, "fy": 500.0}))
    with pytest.raises(DataError, match=r"camera.json: has fx, fy but misses cx, cy"):
        read_camera(p)
    p.write_text(json.dumps({"height": 64}))
    with pytest.raises(DataError, match=r"camera.json: missing width"):
        read_camera(p)
