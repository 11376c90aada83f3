import numpy as np
import pytest

from texpose.data import PoseEstimate
from texpose.eval import AdiMetric, EvalConfig, add_error, adi_error, auc, evaluate, proj2d_error, re_te, recall
from texpose.eval.evaluate import load_eval_points
from texpose.geometry import make_K, make_T, random_rotations, symmetry_transforms
from texpose.geometry.rotations import axis_angle_to_matrix


def test_add_zero_at_gt_and_translation_offset(rng):
    pts = rng.normal(size=(1000, 3)) * 50
    T = make_T(random_rotations(rng, 1)[0], [0, 0, 800])
    assert add_error(T, T, pts)[0] == 0
    T2 = T.copy()
    T2[:3, 3] += [3.0, 4.0, 0.0]
    assert add_error(T2, T, pts)[0] == pytest.approx(5.0)
    re, te = re_te(T2, T)
    assert re[0] == pytest.approx(0, abs=1e-6) and te[0] == pytest.approx(5.0)


def test_add_rotation_by_hand():
    # two points at distance r from the rotation axis: ADD = chord length 2 r sin(theta / 2)
    pts = np.array([[10.0, 0, 0], [-10.0, 0, 0]])
    T = np.eye(4)
    T[2, 3] = 500
    T2 = T.copy()
    T2[:3, :3] = axis_angle_to_matrix(np.array([0, 0, np.radians(30)]))
    assert add_error(T2, T, pts)[0] == pytest.approx(2 * 10 * np.sin(np.radians(15)))
    assert re_te(T2, T)[0][0] == pytest.approx(30.0)


def test_adi_matches_brute_force(rng):
    pts = rng.normal(size=(300, 3)) * 30
    Tg = np.stack([make_T(R, rng.normal(size=3) * 100 + [0, 0, 700]) for R in random_rotations(rng, 6)])
    Te = np.stack([make_T(R, rng.normal(size=3) * 100 + [0, 0, 700]) for R in random_rotations(rng, 6)])
    got = AdiMetric(pts)(Te, Tg)
    for i in range(6):
        pe = pts @ Te[i, :3, :3].T + Te[i, :3, 3]
        pg = pts @ Tg[i, :3, :3].T + Tg[i, :3, 3]
        ref = np.linalg.norm(pe[:, None] - pg[None], axis=-1).min(1).mean()
        assert got[i] == pytest.approx(ref, rel=1e-9)


def test_eggbox_symmetry_adds_vs_add(lmo, lmo_scene):
    pts = load_eval_points(lmo, 10)
    info = lmo.models_info[10]
    S = info.symmetries_discrete[0]
    T = lmo_scene.gt[lmo_scene.image_ids[0]][[g.obj_id for g in lmo_scene.gt[lmo_scene.image_ids[0]]].index(10)].T_m2c
    T_sym = T @ S
    adi = adi_error(T_sym, T, pts)[0]
    add = add_error(T_sym, T, pts)[0]
    # the scanned eggbox is only nearly symmetric: ~2 mm of ADD-S remain
    assert adi < 0.02 * info.diameter and add > 0.3 * info.diameter
    syms = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous, info.diameter)
    assert len(syms) == 2 and np.allclose(syms[0], np.eye(4))


def test_continuous_symmetry_discretised():
    syms = symmetry_transforms([], [(np.array([0, 0, 1.0]), np.array([0, 0, 0.0]))], 100.0)
    assert len(syms) == int(np.ceil(np.pi / 0.01))
    angles = np.degrees(np.arctan2(syms[:, 1, 0], syms[:, 0, 0]))
    assert np.allclose(np.diff(np.sort(angles % 360))[:5], 360 / len(syms))


def test_proj2d_by_hand():
    K = make_K(500, 500, 320, 240)
    pts = np.array([[0, 0, 0.0], [10, 0, 0]])
    T = make_T(np.eye(3), [0, 0, 1000])
    T2 = make_T(np.eye(3), [2, 0, 1000])  # 2 mm at 1 m with f = 500: 1 px
    assert proj2d_error(T2, T, pts, K)[0] == pytest.approx(1.0)


def test_recall_and_auc_by_hand():
    e = np.array([0.0, 1.0, 2.0, 3.0, np.inf, np.nan])
    assert recall(e, 2.0) == pytest.approx(2 / 6)  # strict: 2.0 is not below 2.0
    assert auc(np.zeros(10), 1.0) == 1.0 and auc(np.full(10, 5.0), 1.0) == 0.0
    # uniform errors on [0, d]: the AUC is ~ 1/2
    assert auc(np.linspace(0, 1, 10001), 1.0, n=1000) == pytest.approx(0.5, abs=2e-3)


def test_evaluate_perturbed_known_amounts(lmo, lmo_scene):
    """Translate every duck estimate by exactly 0.05 d or 0.15 d: recall is the share of the former."""
    ims = lmo_scene.image_ids[:20]
    d = lmo.models_info[9].diameter
    ests = []
    n_good = 0
    for k, im in enumerate(ims):
        for g in lmo_scene.gt[im]:
            if g.obj_id != 9:
                continue
            T = g.T_m2c.copy()
            good = k % 3 != 0
            T[0, 3] += (0.05 if good else 0.15) * d
            n_good += good
            ests.append(PoseEstimate(2, im, 9, 1.0, T))
    # one image's estimate is missing: a failure
    dropped = ests.pop()
    n_good -= int(abs(dropped.T_m2c[0, 3] - lmo_scene.gt[dropped.im_id][[g.obj_id for g in lmo_scene.gt[dropped.im_id]].index(9)].T_m2c[0, 3]) < 0.1 * d)
    rep = evaluate(lmo, ests, EvalConfig(im_ids=ims, obj_ids=[9]))
    r = rep.per_object[9]
    assert r["n"] == len(ests) + 1 and r["n_found"] == len(ests)
    assert r["add_s_recall"] == pytest.approx(n_good / r["n"])
    assert r["cm5deg5_recall"] == pytest.approx(1 - 1 / r["n"])  # 0.15 d of the duck = 16 mm < 5 cm
    assert r["mean_re_deg"] == pytest.approx(0, abs=1e-4)
    assert r["median_z_ratio"] == pytest.approx(1.0)  # moved sideways only


def test_evaluate_median_rotation_and_depth_ratio(lmo, lmo_scene):
    """Estimates pushed back or forth along z by known factors and turned by known angles: the medians."""
    ims = lmo_scene.image_ids[:9]
    ests = []
    for k, im in enumerate(ims):
        for g in lmo_scene.gt[im]:
            if g.obj_id == 9:
                T = g.T_m2c.copy()
                T[:3, 3] *= 1.0 + (-1) ** k * 0.01 * k  # z ratios 0.93 .. 1.08, median 1.00; errors median 0.04
                T[:3, :3] = T[:3, :3] @ axis_angle_to_matrix(np.array([0, 0, np.radians(2.0 * k)]))
                ests.append(PoseEstimate(2, im, 9, 1.0, T))
    r = evaluate(lmo, ests, EvalConfig(im_ids=ims, obj_ids=[9])).per_object[9]
    assert r["median_z_ratio"] == pytest.approx(1.00)
    assert r["median_depth_error"] == pytest.approx(0.04)
    assert r["median_re_deg"] == pytest.approx(8.0, abs=0.05)  # BOP GT rotations are rounded


def test_evaluate_symmetric_picks_closest(lmo, lmo_scene):
    ims = lmo_scene.image_ids[:5]
    S = lmo.models_info[10].symmetries_discrete[0]
    ests = [PoseEstimate(2, im, 10, 1.0, g.T_m2c @ S) for im in ims for g in lmo_scene.gt[im] if g.obj_id == 10]
    r = evaluate(lmo, ests, EvalConfig(im_ids=ims)).per_object[10]
    assert r["symmetric"] and r["add_s_recall"] == 1.0 and r["cm5deg5_recall"] == 1.0
    assert r["proj2d_recall"] == 1.0
    r2 = evaluate(lmo, ests, EvalConfig(im_ids=ims, symmetric=[])).per_object[10]
    assert r2["add_s_recall"] == 0.0 and r2["cm5deg5_recall"] == 0.0
