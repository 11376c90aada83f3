"""The wide-reach pose search (texpose.pose.search) on a ray-cast photo of the demo object."""
import numpy as np
import pytest

from texpose.data.demo_object import write_demo_objects
from texpose.geometry.camera import make_K
from texpose.geometry.conventions import make_T
from texpose.geometry.mesh import load_mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.geometry.rotations import random_rotation_by_angle, rotation_error_deg
from texpose.pose.search import PoseSearchConfig, search_pose

K = make_K(572.4, 573.6, 160.0, 120.0)
FAST = PoseSearchConfig(enabled=True, candidates=80, keep=2, fine_candidates=20, reach_deg=35.0)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 320 x 240 'photo' of the demo object's CAD colours with another gain, offset and cast (what ZNCC
    must ignore) over a noise background, its visible mask with a corner hidden, and the GT pose."""
    obj = write_demo_objects(tmp_path_factory.mktemp("obj"), [1], seed=0, subdivisions=4)[1]
    caster = MeshRaycaster(load_mesh(obj.cad_path))
    rng = np.random.default_rng(0)
    R = random_rotation_by_angle(rng, 70.0)[0]
    T = make_T(R, np.array([5.0, -8.0, 600.0]))
    gb = caster.render(T, K, 240, 320)
    img = rng.uniform(0, 1, (240, 320, 3)).astype(np.float32)
    img[gb.hit] = np.clip(gb.color[gb.hit] * np.array([1.3, 0.9, 0.7]) + 0.05, 0, 1)
    mask = gb.hit.copy()
    ys, xs = np.nonzero(mask)
    mask[ys.max() - 8:] = False  # an occluder hides the bottom rows: they are left out of the mask
    return caster, (img * 255).astype(np.uint8), mask, T


def test_search_brings_a_pose_20_deg_off_within_a_few_degrees(scene):
    caster, img, mask, T = scene
    rng = np.random.default_rng(1)
    T0 = T.copy()
    T0[:3, :3] = random_rotation_by_angle(rng, 20.0)[0] @ T[:3, :3]
    T0[:3, 3] += np.array([4.0, -3.0, 18.0])  # about 4 px aside and 3 % deeper
    r = search_pose(caster, img, mask, K, T0, FAST, np.random.default_rng(2))
    e0, e1 = float(rotation_error_deg(T0[:3, :3], T[:3, :3])), float(rotation_error_deg(r.T_m2c[:3, :3], T[:3, :3]))
    assert r.moved and r.score > r.score0
    assert e0 > 19 and e1 < 6, (e0, e1)
    assert np.linalg.norm(r.T_m2c[:3, 3] - T[:3, 3]) < np.linalg.norm(T0[:3, 3] - T[:3, 3])


def test_search_keeps_the_right_pose(scene):
    caster, img, mask, T = scene
    r = search_pose(caster, img, mask, K, T, FAST, np.random.default_rng(3))
    assert float(rotation_error_deg(r.T_m2c[:3, :3], T[:3, :3])) < 3.0
    assert np.linalg.norm(r.T_m2c[:3, 3] - T[:3, 3]) < 15.0


def test_guard_keeps_the_prediction_when_nothing_scores_better(scene):
    caster, img, mask, T = scene
    r = search_pose(caster, img, mask, K, T, PoseSearchConfig(candidates=5, fine_candidates=0, min_gain=10.0),
                    np.random.default_rng(4))
    assert not r.moved and np.array_equal(r.T_m2c, T) and r.score == r.score0


def test_search_config_is_checked():
    with pytest.raises(ValueError, match="reach_deg"):
        PoseSearchConfig(reach_deg=0)
    with pytest.raises(ValueError, match="scale"):
        PoseSearchConfig(scale=1.5)
    with pytest.raises(ValueError, match="candidates"):
        PoseSearchConfig(candidates=0)


def test_the_labels_search_names_a_cad_model_without_colours(tmp_path):
    """The loop's labels stage (predict.search) compares colours: a model without any is refused by name."""
    from types import SimpleNamespace

    import trimesh

    from texpose.data.io import DataError
    from texpose.pipeline.config import PredictConfig
    from texpose.pipeline.stages import searched_labels

    path = tmp_path / "obj_000001.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.creation.icosphere(2, radius=40.0)))
    ds = SimpleNamespace(scene=lambda *a: None, model_path=lambda oid: path)
    cfg = SimpleNamespace(predict=PredictConfig(search=PoseSearchConfig(enabled=True)), scene_id=0, split="test",
                          seed=0, progress=False)
    with pytest.raises(DataError, match="obj_000001.ply: predict.search .* neither vertex colours nor a texture"):
        searched_labels(cfg, ds, {1: []})
