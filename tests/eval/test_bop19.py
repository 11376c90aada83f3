"""BOP'19 scores (texpose.eval.bop19) on hand-made cases: LM-O GT poses, symmetries, known
translations, missing and extra estimates, greedy matching, and VSD on a Blender-rendered box."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from texpose.data.results import PoseEstimate, check_bop19_results, write_results
from texpose.eval.bop19 import (Bop19Config, distance_image, evaluate_bop19, greedy_matches, vsd_errors)
from texpose.eval.evaluate import EvalConfig, evaluate, load_eval_points
from texpose.eval.pose_metrics import mssd_mspd, sym_points
from texpose.geometry.rotations import axis_angle_to_matrix
from texpose.geometry.symmetry import symmetry_transforms

IMS = list(range(0, 40))  # a slice of LM-O scene 2 keeps the tests fast


def _gt_estimates(scene, ims, transform=None):
    out = []
    for im in ims:
        for g in scene.gt.get(im, []):
            T = g.T_m2c if transform is None else transform(g)
            out.append(PoseEstimate(2, im, g.obj_id, 1.0, T))
    return out


def _n_targets(ds, ims):
    return sum(t.inst_count for t in ds.targets() if t.scene_id == 2 and t.im_id in ims)


def test_gt_estimates_give_ar_one(lmo, lmo_scene):
    ims = [i for i in IMS if i in lmo_scene.gt]
    r = evaluate_bop19(lmo, _gt_estimates(lmo_scene, ims), "test", [2], ims)
    assert r.ar == 1.0 and r.ar_mssd == 1.0 and r.ar_mspd == 1.0
    assert r.ar_vsd is None and r.ar_over == ["mssd", "mspd"]  # LM-O here has no depth/
    assert any("VSD not computed" in n for n in r.notes)
    assert r.n_targets == _n_targets(lmo, ims)
    assert all(v["ar"] == 1.0 for v in r.per_object.values())


def test_missing_and_lower_scored_estimates(lmo, lmo_scene):
    ims = [i for i in IMS if i in lmo_scene.gt]
    ests = _gt_estimates(lmo_scene, ims)
    n = _n_targets(lmo, ims)
    # drop every estimate of the duck: its targets count as wrong
    no_duck = [e for e in ests if e.obj_id != 9]
    n_duck = sum(t.inst_count for t in lmo.targets() if t.im_id in ims and t.obj_id == 9)
    r = evaluate_bop19(lmo, no_duck, "test", [2], ims)
    assert r.ar_mssd == pytest.approx(1 - n_duck / n) and r.per_object[9]["ar"] == 0.0
    # a wrong second estimate with a lower score is ignored (inst_count = 1: top-1 only) ...
    bad = []
    for e in ests:
        T = e.T_m2c.copy()
        T[:3, 3] += 500.0
        bad.append(PoseEstimate(e.scene_id, e.im_id, e.obj_id, 0.5, T))
    assert evaluate_bop19(lmo, ests + bad, "test", [2], ims).ar == 1.0
    # ... and replaces the right one when it scores higher
    worse = [PoseEstimate(e.scene_id, e.im_id, e.obj_id, 2.0, e.T_m2c) for e in bad]
    assert evaluate_bop19(lmo, ests + worse, "test", [2], ims).ar == 0.0


def test_known_translation_gives_known_mssd_mspd(lmo, lmo_scene):
    pts = load_eval_points(lmo, 9)
    d = lmo.models_info[9].diameter
    im = next(i for i in IMS if any(g.obj_id == 9 for g in lmo_scene.gt.get(i, [])))
    g = next(g for g in lmo_scene.gt[im] if g.obj_id == 9)
    K = lmo_scene.camera(im).cam_K
    T = g.T_m2c.copy()
    T[0, 3] += 12.0  # 12 mm sideways
    mssd, mspd = mssd_mspd(T, g.T_m2c, pts, pts[None], K)
    assert mssd == pytest.approx(12.0, abs=1e-9)  # a translation moves every point by its length
    z = pts @ g.T_m2c[2, :3] + g.T_m2c[2, 3]
    assert mspd == pytest.approx(K[0, 0] * 12.0 / z.min(), rel=1e-9)  # u shifts by fx dx / z: largest at min z
    # in the recall: correct from theta x d > 12 mm and from 5k px > mspd on
    r = evaluate_bop19(lmo, [PoseEstimate(2, im, 9, 1.0, T)], "test", [2], [im], {9})
    assert r.ar_mssd == pytest.approx(np.mean(np.asarray(Bop19Config().mssd_ths) * d > 12.0))
    assert r.ar_mspd == pytest.approx(np.mean(np.arange(5, 51, 5) > mspd))


@pytest.mark.parametrize("oid", [10, 11])  # eggbox, glue: one discrete symmetry each
def test_discrete_symmetry_is_correct(lmo, lmo_scene, oid):
    info = lmo.models_info[oid]
    S = np.asarray(info.symmetries_discrete[0]).reshape(4, 4)
    ims = [i for i in IMS if any(g.obj_id == oid for g in lmo_scene.gt.get(i, []))][:5]
    ests = [e for e in _gt_estimates(lmo_scene, ims, lambda g: g.T_m2c @ S) if e.obj_id == oid]
    r = evaluate_bop19(lmo, ests, "test", [2], ims, {oid})
    assert r.ar == 1.0
    # the same pose is wrong for an object without that symmetry (the flip moves points by > 0.4 d)
    pts = load_eval_points(lmo, oid)
    g = next(g for g in lmo_scene.gt[ims[0]] if g.obj_id == oid)
    mssd, _ = mssd_mspd(ests[0].T_m2c, g.T_m2c, pts, pts[None], np.eye(3))
    assert mssd > 0.4 * info.diameter  # wrong at 8 of the 10 thresholds


def test_continuous_symmetry_discretised():
    """A cylinder about z: any rotation about its axis is (nearly) free, a tilt is not."""
    cyl = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=64)
    pts = np.asarray(cyl.vertices)
    d = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    syms = symmetry_transforms([], [(np.array([0, 0, 1.0]), np.zeros(3))], d, 0.01)
    assert len(syms) == int(np.ceil(np.pi / 0.01))  # bop_toolkit: ceil(pi / step) rotations, identity included
    ps = sym_points(pts, syms)
    T_gt = np.eye(4)
    T_gt[:3, 3] = [10, -20, 800]
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    T_e = T_gt.copy()
    T_e[:3, :3] = axis_angle_to_matrix(np.array([0, 0, np.radians(37.3)]))
    mssd, mspd = mssd_mspd(T_e, T_gt, pts, ps, K)
    step = 2 * np.pi / len(syms)
    assert mssd <= 40.0 * step / 2 + 1e-6 and mssd < 0.05 * d and mspd < 5
    T_e[:3, :3] = axis_angle_to_matrix(np.array([np.radians(30.0), 0, 0]))
    assert mssd_mspd(T_e, T_gt, pts, ps, K)[0] > 0.2 * d


def test_greedy_matching_two_instances():
    """Two GT instances, three estimates in descending score: the first takes the instance of
    lowest error below the threshold, the second the other one, the third finds none free."""
    err = np.array([[[0.1], [0.05]],
                    [[0.2], [0.01]],
                    [[0.01], [0.3]]])  # (E=3, G=2, C=1)
    assert greedy_matches(err, np.array([0.25]))[0] == 2    # e0 -> g1, e1 -> g0 (0.2 < 0.25), e2: none
    assert greedy_matches(err, np.array([0.15]))[0] == 2    # e0 -> g1, e1: g0 at 0.2 fails, e2 -> g0
    assert greedy_matches(err, np.array([0.04]))[0] == 2    # e0: none below; e1 -> g1; e2 -> g0
    assert greedy_matches(err[:2], np.array([0.25]))[0] == 2 and greedy_matches(err[:1], np.array([0.25]))[0] == 1
    two = np.concatenate([err, err + 1.0], -1)               # a second column, matched on its own
    assert list(greedy_matches(two, np.array([0.25, 0.25]))) == [2, 0]


def test_vsd_hand_cases():
    """Distance images of flat squares: a lateral shift of s px of a w-px square gives 2s / (w + s);
    a shift in depth beyond tau x d costs every overlapping pixel."""
    K = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
    depth = np.zeros((48, 64))
    depth[20:30, 28:38] = 950.0
    shifted = np.zeros_like(depth)
    shifted[20:30, 30:40] = 950.0
    test = distance_image(depth, K)
    e = vsd_errors(test, distance_image(shifted, K), test, 15.0, np.array([0.05, 0.3]), 173.2)
    assert e == pytest.approx([2 * 2 / (10 + 2)] * 2)
    back = np.where(depth > 0, 980.0, 0.0)
    e = vsd_errors(test, distance_image(back, K), test, 15.0, np.array([0.05, 0.1, 0.15, 0.2, 0.3]), 173.2)
    assert e == pytest.approx([1, 1, 1, 0, 0])  # 30 mm (x the ray factor ~1.0) vs tau x 173 mm
    assert vsd_errors(test, np.zeros_like(test), np.zeros_like(test), 15.0, np.array([0.1]), 100.0)[0] == 1.0


@pytest.mark.blender
def test_vsd_on_a_rendered_box(tmp_path):
    """texpose render writes the depth of a 100 mm box seen head-on (front face at 950 mm); VSD of
    the GT pose is 0 and a 2 px (19 mm) sideways shift gives the hand-computed 2s / (w + s)."""
    from texpose.data.bop import BopScene
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.render.runner import run_job
    from texpose.render.spec import job_from_dict

    box = trimesh.creation.box((100.0, 100.0, 100.0))
    box.visual.vertex_colors = np.tile([200, 200, 200, 255], (len(box.vertices), 1)).astype(np.uint8)
    path = tmp_path / "obj_000001.ply"
    box.export(path)
    K = [100.0, 0, 32.0, 0, 100.0, 24.0, 0, 0, 1]
    T_gt = np.eye(4)
    T_gt[:3, 3] = [5.0, 5.0, 1000.0]  # x in [-45, 55] mm -> u in [27.3, 37.8]: 10 pixel centres
    (tmp_path / "scene_gt.json").write_text(json.dumps(
        {"0": [{"cam_R_m2c": np.eye(3).reshape(-1).tolist(), "cam_t_m2c": T_gt[:3, 3].tolist(), "obj_id": 1}]}))
    (tmp_path / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": K, "depth_scale": 1.0}}))
    job = job_from_dict({"objects": [{"path": str(path), "obj_id": 1}], "out_dir": str(tmp_path / "out"),
                         "camera": {"width": 64, "height": 48},
                         "pose": {"kind": "list", "scene_gt": str(tmp_path / "scene_gt.json"),
                                  "scene_camera": str(tmp_path / "scene_camera.json")},
                         "recipe": {"name": "black"}, "render": {"samples": 1, "threads": 1}})
    out = run_job(job.validate(), progress=False)
    chunk = next(p for p in (out / "test" / "000000", out / "train_pbr" / "000000") if p.is_dir())
    scene = BopScene(chunk)
    Kc = scene.camera(0).cam_K
    test = distance_image(scene.depth_mm(0), Kc)
    assert (scene.depth_mm(0) > 0).sum() == 100 and np.allclose(scene.depth_mm(0)[scene.depth_mm(0) > 0], 950, atol=1)
    caster = MeshRaycaster(load_mesh(path))

    def dist(T):
        return distance_image(caster.render(T, Kc, 48, 64, with_color=False).depth, Kc)

    taus = np.asarray(Bop19Config().vsd_taus)
    d = float(np.sqrt(3) * 100)
    assert vsd_errors(test, dist(T_gt), dist(T_gt), 15.0, taus, d) == pytest.approx(np.zeros(10), abs=0.011)
    T_e = T_gt.copy()
    T_e[0, 3] += 19.0  # 2 px at 950 mm, fx 100
    assert vsd_errors(test, dist(T_e), dist(T_gt), 15.0, taus, d) == pytest.approx(np.full(10, 4 / 12), abs=0.011)


def test_eval_report_and_results_check(lmo, lmo_scene, tmp_path):
    ims = [i for i in IMS if i in lmo_scene.gt][:10]
    ests = _gt_estimates(lmo_scene, ims)
    rep = evaluate(lmo, ests, EvalConfig(scene_ids=[2], im_ids=ims, bop19=True))
    assert rep.bop19["ar"] == 1.0 and rep.to_json()["bop19"]["n_targets"] == _n_targets(lmo, ims)
    assert all(v["ar_mssd"] == 1.0 and v["ar_vsd"] is None for v in rep.per_object.values())
    assert "ar_mspd" in rep.table() and "BOP'19 over" in rep.table()
    p = tmp_path / "r.csv"
    write_results(p, ests)
    assert check_bop19_results(p) == []
    lines = p.read_text().splitlines()
    bad = [lines[0].replace("time", "runtime")] + lines[1:]
    cols = bad[1].split(",")
    bad[1] = ",".join(cols[:6] + ["3.5"])  # another time than its image's other estimates
    p.write_text("\n".join(bad) + "\n")
    probs = check_bop19_results(p)
    assert any("header" in x for x in probs) and any("one time per image" in x for x in probs)


def test_results_with_nan_rejected(tmp_path):
    from texpose.data.io import DataError
    from texpose.data.results import read_results

    p = tmp_path / "r.csv"
    p.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.9,1 0 0 0 1 0 0 0 1,0 nan 800,-1\n")
    with pytest.raises(DataError, match="line 2: NaN"):
        read_results(p)
    assert any("NaN" in x for x in check_bop19_results(p))
