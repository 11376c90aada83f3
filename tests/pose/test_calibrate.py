"""Label-free depth calibration: box ratios, the fit, applying and storing it, bad input."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from texpose.data.io import DataError
from texpose.data.results import PoseEstimate, write_results
from texpose.geometry.camera import project, project_model
from texpose.geometry.conventions import make_T
from texpose.pose.calibrate import DepthCalibration, box_depth_ratio, fit_depth_calibration
from texpose.pose.crops import jitter_bbox
from texpose.pose.predict import estimates_with_boxes

K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])  # LM-O camera
PTS = np.random.default_rng(0).uniform(-1, 1, (400, 3)) * [50.0, 35.0, 25.0]  # an object about 120 mm wide


def _box(T):
    uv = project_model(PTS, T, K)
    return [uv[:, 0].min(), uv[:, 1].min(), np.ptp(uv[:, 0]), np.ptp(uv[:, 1])]


def _scene(n, bias, seed=0):
    """n images: true poses, estimates with depth x bias (along the ray), jittered amodal boxes."""
    rng = np.random.default_rng(seed)
    out = []
    for im in range(n):
        t = np.array([rng.uniform(-150, 150), rng.uniform(-100, 100), rng.uniform(700, 1100)])
        T_gt = make_T(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), t)
        T_est = T_gt.copy()
        T_est[:3, 3] *= bias
        box = jitter_bbox(_box(T_gt), rng, 0.1, 0.1).tolist()  # the benchmark's +-10 % jitter
        out.append((T_gt, PoseEstimate(2, im, 9, 1.0, T_est), box))
    return out


def test_box_ratio_is_one_at_the_true_pose_and_tracks_the_depth():
    T = make_T(Rotation.from_euler("xyz", [20, -30, 10], degrees=True).as_matrix(), [30.0, -20.0, 900.0])
    box = _box(T)
    assert box_depth_ratio(T, box, PTS, K) == pytest.approx(1.0, abs=1e-9)
    closer = T.copy()
    closer[:3, 3] *= 0.95
    assert box_depth_ratio(closer, box, PTS, K) == pytest.approx(1 / 0.95, rel=0.01)
    with pytest.raises(DataError, match="no area"):
        box_depth_ratio(T, [10, 10, 0, 5], PTS, K)


@pytest.mark.parametrize("bias", [0.955, 1.04])
def test_fit_recovers_a_depth_bias_from_jittered_boxes_and_keeps_the_projection(bias):
    # per image the ratio's spread is ~6 % (the +-10 % box scale), so the median of n has a
    # standard error of ~7.5 % / sqrt(n): 0.5 % at n = 200 (LM-O's 62 train images: ~1 %)
    scene = _scene(200, bias)
    cal = fit_depth_calibration([(e, b) for _, e, b in scene], {9: PTS}, {e.im_id: K for _, e, _ in scene})
    assert cal.n[9] == 200 and cal.quartiles[9][0] < cal.scales[9] < cal.quartiles[9][1]
    assert cal.scales[9] * bias == pytest.approx(1.0, abs=0.015)
    fixed = cal.apply([e for _, e, _ in scene])
    z = np.array([f.T_m2c[2, 3] / g[2, 3] for (g, _, _), f in zip(scene, fixed)])
    assert np.abs(np.median(z) - 1) < 0.015 < np.abs(bias - 1)
    for (_, e, _), f in zip(scene, fixed):  # moved along the ray: same projected centre, same rotation
        np.testing.assert_allclose(project(f.T_m2c[:3, 3][None], K), project(e.T_m2c[:3, 3][None], K), atol=1e-9)
        np.testing.assert_array_equal(f.T_m2c[:3, :3], e.T_m2c[:3, :3])
    assert scene[0][1].T_m2c[2, 3] != fixed[0].T_m2c[2, 3]  # the input is not changed in place


def test_too_few_images_leave_the_object_uncalibrated_and_round_trip(tmp_path):
    scene = _scene(3, 0.9)
    cal = fit_depth_calibration([(e, b) for _, e, b in scene], {9: PTS}, {e.im_id: K for _, e, _ in scene})
    assert cal.scales == {}
    assert cal.apply([scene[0][1]])[0].T_m2c[2, 3] == scene[0][1].T_m2c[2, 3]
    cal = DepthCalibration({9: 1.04, 1: 0.97}, {9: 60, 1: 55}, {9: (1.0, 1.08), 1: (0.9, 1.0)})
    cal.save(tmp_path / "cal.json")
    back = DepthCalibration.load(tmp_path / "cal.json")
    assert back.scales == cal.scales and back.n == cal.n and back.quartiles == cal.quartiles


@pytest.mark.parametrize("text,msg", [("{", "cal.json"), ('{"objects": {"9": {}}}', "not a depth calibration"),
                                      ('{"objects": {"9": {"scale": 3.0}}}', r"outside \(0.5, 2\)")])
def test_bad_calibration_files_name_the_file(tmp_path, text, msg):
    p = tmp_path / "cal.json"
    p.write_text(text)
    with pytest.raises(DataError, match=msg):
        DepthCalibration.load(p)


def test_estimates_with_boxes_pairs_the_csv_with_the_index_and_checks_it(tmp_path):
    scene = _scene(3, 1.0)
    write_results(tmp_path / "results.csv", [e for _, e, _ in scene[:2]])
    idx = {"scene_id": 2, "masks": [
        {"im_id": 0, "obj_id": 9, "est_idx": 0, "file": "mask_visib/000000_000000.png", "score": 1.0,
         "bbox": scene[0][2], "pose_found": True},
        {"im_id": 1, "obj_id": 9, "est_idx": 0, "file": "mask_visib/000001_000000.png", "score": 1.0,
         "bbox": scene[1][2], "pose_found": True},
        {"im_id": 2, "obj_id": 9, "est_idx": 0, "file": "mask_visib/000002_000000.png", "score": 0.0,
         "bbox": scene[2][2], "pose_found": False}]}
    (tmp_path / "index.json").write_text(json.dumps(idx))
    pairs = estimates_with_boxes(tmp_path / "results.csv", tmp_path / "index.json")
    assert [(e.im_id, box, f.name) for e, box, f in pairs] == \
        [(0, scene[0][2], "000000_000000.png"), (1, scene[1][2], "000001_000000.png")]
    idx["masks"][0]["im_id"] = 5  # the index and the CSV disagree on which image comes first
    (tmp_path / "index.json").write_text(json.dumps(idx))
    with pytest.raises(DataError, match="estimate of image 0 object 9 where .*index.json has image 5"):
        estimates_with_boxes(tmp_path / "results.csv", tmp_path / "index.json")
    idx["masks"][0]["im_id"] = 0
    idx["masks"][2]["pose_found"] = True  # three masks with a pose, two estimates
    (tmp_path / "index.json").write_text(json.dumps(idx))
    with pytest.raises(DataError, match="2 estimates of scene 2 but 3 masks"):
        estimates_with_boxes(tmp_path / "results.csv", tmp_path / "index.json")
