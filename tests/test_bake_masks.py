"""The default masks of ``texpose bake --dataset``: a generated scene of a blue bottle with a red box in front of
its lower part in every photo (ray cast and composited in numpy). With the box's pose in scene_gt.json the
masks are z-buffered from both objects and the bottle stays blue where the box hid it; with the bottle's pose
alone the masks are its CAD silhouettes, the box is learned as its texture, and the report says so."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

BLUE = np.array([0.15, 0.3, 0.85])
RED = np.array([0.85, 0.1, 0.1])
K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
H, W = 120, 160
N_IMAGES = 10


def _coloured(m: trimesh.Trimesh, rgb: np.ndarray) -> trimesh.Trimesh:
    m.visual.vertex_colors = np.tile(np.append(np.round(rgb * 255), 255).astype(np.uint8), (len(m.vertices), 1))
    return m


def _look_at(azim: float, elev: float, dist: float, shift: np.ndarray) -> np.ndarray:
    """T_m2c of a camera at (azim, elev) deg, ``dist`` mm from the model origin, looking at it (model +z up in
    the image), the model moved by ``shift`` mm in the camera frame."""
    a, e = np.radians(azim), np.radians(elev)
    p = dist * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
    z = -p / dist
    y = np.array([0.0, 0.0, -1.0]) - z * -z[2]
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z])  # rows: the camera axes in the model frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ p + shift
    return T


def _box_in_front(T_bottle: np.ndarray, im: int) -> np.ndarray:
    """The occluder's T_m2c in photo ``im``: axis-aligned with the camera, 250 mm from it, over the lower part of
    the bottle's image (even ``im``) or its upper part (odd), an edge 4 px from the bottle's centre: what it
    hides in one photo, other photos see."""
    c = T_bottle[:3, 3]
    T = np.eye(4)
    T[:3, 3] = c * (250.0 / c[2]) + [0.0, 30.0 if im % 2 == 0 else -30.0, 0.0]
    return T


def write_scene(root: Path, with_occluder_pose: bool = True) -> Path:
    """A BOP dataset: models/obj_000001.ply (a blue cylinder, 60 x 120 mm), obj_000002.ply (a red box) and
    test/000000 with N_IMAGES 160 x 120 photos of the bottle from all around, behind the box (Lambertian
    shading, noise background). scene_gt.json holds both objects, or (``with_occluder_pose`` False) the bottle
    only."""
    from texpose.data.bop import GTPose, ModelInfo, SceneCamera, write_models_info, write_scene_camera, write_scene_gt
    from texpose.data.io import write_image
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster, raycast_scene

    (root / "models").mkdir(parents=True)
    _coloured(trimesh.creation.cylinder(radius=30.0, height=120.0, sections=32), BLUE).export(
        root / "models" / "obj_000001.ply")
    _coloured(trimesh.creation.box((80.0, 50.0, 20.0)), RED).export(root / "models" / "obj_000002.ply")
    meshes = {o: load_mesh(root / "models" / f"obj_{o:06d}.ply") for o in (1, 2)}
    write_models_info(root / "models" / "models_info.json",
                      {o: ModelInfo(o, m.diameter, m.bbox_min, m.extent) for o, m in meshes.items()})
    casters = [MeshRaycaster(meshes[1]), MeshRaycaster(meshes[2])]
    rng = np.random.default_rng(3)
    scene = root / "test" / "000000"
    cams, gts = {}, {}
    for im in range(N_IMAGES):
        Tb = _look_at(360.0 * im / N_IMAGES + rng.uniform(-10, 10), rng.uniform(0, 25), rng.uniform(380, 420),
                      np.array([*rng.uniform(-15, 15, 2), 0.0]))
        To = _box_in_front(Tb, im)
        sc = raycast_scene(casters, [Tb, To], K, H, W, with_color=True, keep_gbuffers=True)
        bg = np.kron(rng.uniform(0.3, 0.6, (H // 8, W // 8, 1)) * np.ones(3), np.ones((8, 8, 1)))
        img = bg
        for i, gb in enumerate(sc.gbuffers):
            shade = 0.6 + 0.4 * np.clip(-gb.normal_c[..., 2], 0, 1)
            img = np.where((sc.inst == i)[..., None], gb.color * shade[..., None], img)
        write_image(scene / "rgb" / f"{im:06d}.png", (np.clip(img, 0, 1) * 255).astype(np.uint8))
        cams[im] = SceneCamera(K.copy(), 1.0)
        gts[im] = [GTPose(1, Tb)] + ([GTPose(2, To)] if with_occluder_pose else [])
    write_scene_camera(scene / "scene_camera.json", cams)
    write_scene_gt(scene / "scene_gt.json", gts)
    return root


def hidden_colours(out: Path, root: Path) -> np.ndarray:
    """The colours (N, 3) of the baked bottle (its BOP PLY, unlit) at the pixels where the box hid it, all photos."""
    from texpose.data.bop import BopDataset
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster, raycast_scene
    from texpose.pipeline.learn_bake import render_textured

    scene = BopDataset(root).scene(0)
    casters = [MeshRaycaster(load_mesh(root / "models" / f"obj_{o:06d}.ply")) for o in (1, 2)]
    baked = MeshRaycaster(load_mesh(out / "obj_000001.ply"))
    cols = []
    for im in range(N_IMAGES):
        Tb = scene.gt[im][0].T_m2c
        sc = raycast_scene(casters, [Tb, _box_in_front(Tb, im)], K, H, W)
        rgb, hit = render_textured(None, Tb, K, H, W, baked)
        cols.append(rgb[sc.masks[0] & ~sc.masks_visib[0] & hit])
    return np.concatenate(cols)


def occluder_share(cols: np.ndarray) -> np.ndarray:
    """Where each colour lies on the line from BLUE (0) to RED (1)."""
    d = RED - BLUE
    return (cols - BLUE) @ d / (d @ d)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """(the scene with both poses in scene_gt.json, the same photos with the bottle's pose only)."""
    base = tmp_path_factory.mktemp("bottle_behind_box")
    return write_scene(base / "both"), write_scene(base / "bottle_only", with_occluder_pose=False)


def tiny_config():
    from texpose.bake.bake import BakeConfig
    from texpose.pipeline.learn_bake import LearnBakeConfig
    from texpose.texture.config import LearnConfig, PretrainConfig, TextureConfig

    return LearnBakeConfig(texture=LearnConfig(pretrain=PretrainConfig(iters=40, n_views=16, view_size=32,
                                                                       progress=False),
                                               train=TextureConfig(iters=80, batch_images=4, progress=False),
                                               crop_size=64),
                           bake=BakeConfig(resolution=64, formats=("ply",), progress=False), preview_views=2)


def _inputs(root: Path, out: Path, **kw):
    from texpose.pipeline.learn_bake import BakeInputs

    return BakeInputs(dataset=str(root), scene_id=0, obj_id=1, out=str(out), **kw)


def test_default_masks_follow_the_pose_source(scenes, tmp_path):
    """No learning: which masks load_views builds from each pose source, and what it says of them."""
    from texpose.data.bop import read_scene_gt
    from texpose.data.results import PoseEstimate, write_results
    from texpose.pipeline.learn_bake import SILHOUETTE_WARNING, load_views

    both, bottle_only = scenes
    cfg = tiny_config()
    # scene_gt.json with the box: visible masks, z-buffered from both models, following refined poses
    ds, src_path, src = load_views(_inputs(both, tmp_path / "a"), cfg)
    assert src_path.endswith("scene_gt.json") and src.kind == "visible" and src.other_obj_ids == [2]
    assert src.what.startswith("visible: z-buffered from 2 known objects") and src.views_occluded == N_IMAGES
    assert src.warning is None and 0.3 < src.hidden_fraction < 0.6 and ds.masks_from_poses
    assert all(v.occluded.sum() > 0.2 * (v.mask.sum() + v.occluded.sum()) for v in ds.views)
    rep = src.report()
    assert rep["mask_source"] == "visible" and rep["mask_other_objects"] == 1 and rep["masks"] == src.what
    # the bottle's pose only: CAD silhouettes, and the warning
    ds, _, src = load_views(_inputs(bottle_only, tmp_path / "b"), cfg)
    assert src.kind == "CAD silhouette" and src.warning == SILHOUETTE_WARNING and src.other_obj_ids == []
    assert all(not v.occluded.any() for v in ds.views) and ds.masks_from_poses
    assert "whatever stands in front of the object in a photo is learned as its texture" in SILHOUETTE_WARNING
    # a results CSV holding both objects of the same images (self-supervised: the estimator's poses) counts too;
    # the best-scoring estimate of each object per image is used (a worse box estimate far off is ignored)
    gt = read_scene_gt(both / "test" / "000000" / "scene_gt.json")
    far = np.eye(4)
    far[:3, 3] = [0, 0, 5000.0]
    ests = [PoseEstimate(0, im, g.obj_id, 1.0, g.T_m2c) for im, lst in gt.items() for g in lst]
    ests += [PoseEstimate(0, im, 2, 0.5, far) for im in gt] + [PoseEstimate(1, 0, 2, 9.0, far)]  # other scene
    write_results(tmp_path / "est.csv", ests)
    ds, _, src = load_views(_inputs(bottle_only, tmp_path / "c", poses=str(tmp_path / "est.csv")), cfg)
    assert src.kind == "visible" and src.other_obj_ids == [2] and src.views_occluded == N_IMAGES
    write_results(tmp_path / "est1.csv", [e for e in ests if e.obj_id == 1])
    _, _, src = load_views(_inputs(bottle_only, tmp_path / "d", poses=str(tmp_path / "est1.csv")), cfg)
    assert src.kind == "CAD silhouette" and src.warning
    # explicit masks still win (here: full silhouettes, box included)
    from texpose.data.io import write_image
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster

    caster = MeshRaycaster(load_mesh(both / "models" / "obj_000001.ply"))
    for im, lst in gt.items():
        write_image(tmp_path / "m" / f"{im:06d}_000000.png",
                    caster.render(lst[0].T_m2c, K, H, W, with_color=False).hit.astype(np.uint8) * 255)
    ds, _, src = load_views(_inputs(both, tmp_path / "e", masks=str(tmp_path / "m")), cfg)
    assert src.kind == "given" and src.what == str(tmp_path / "m") and not ds.masks_from_poses
    assert all(not v.occluded.any() for v in ds.views)
    # an image where the box hides the whole bottle is left out
    T = gt[0][0].T_m2c.copy()
    cover = np.eye(4)
    cover[:3, 3] = T[:3, 3] * (150.0 / T[2, 3])  # 150 mm from the camera: 106 x 66 px, over the whole bottle
    from texpose.data.bop import GTPose, write_scene_gt

    write_scene_gt(tmp_path / "hidden.json", {**gt, 0: [gt[0][0], GTPose(2, cover)]})
    ds, _, src = load_views(_inputs(both, tmp_path / "f", poses=str(tmp_path / "hidden.json")), cfg)
    assert [v.im_id for v in ds.views] == list(range(1, N_IMAGES)) and src.hidden[0] == 1.0


@pytest.mark.slow
def test_bake_defaults_keep_the_occluder_out_of_the_texture(scenes, tmp_path):
    """The bake at the defaults (no --poses, no --masks) on the bottle behind the box (~50 s on one thread):
    with the box's pose in scene_gt.json the bottle is blue where the box hid it; with the bottle's pose only
    the box's red is learned there, and report.json and report.html say that occluders may be learned."""
    import html

    from texpose.pipeline.learn_bake import SILHOUETTE_WARNING, run_learn_bake

    both, bottle_only = scenes
    rep = run_learn_bake(_inputs(both, tmp_path / "visible"), tiny_config()).report
    assert rep["mask_source"] == "visible" and rep["mask_other_objects"] == 1 and rep["masks_warning"] is None
    assert rep["masks"].startswith("visible: z-buffered from 2 known objects")
    saved = json.loads((tmp_path / "visible" / "report.json").read_text())
    assert saved["mask_source"] == "visible" and saved["mask_other_obj_ids"] == [2]
    page = html.unescape((tmp_path / "visible" / "report.html").read_text())
    assert "training masks" in page and "visible: z-buffered from 2 known objects" in page
    assert "learned as its texture: give --masks" not in page
    share = occluder_share(hidden_colours(tmp_path / "visible", both))
    # measured: mean colour (0.02, 0.23, 0.88) against BLUE (0.15, 0.3, 0.85): share -0.09, no pixel above 0.5
    assert share.mean() < 0.15 and (share > 0.5).mean() < 0.02, (share.mean(), (share > 0.5).mean())

    rep = run_learn_bake(_inputs(bottle_only, tmp_path / "silhouette"), tiny_config()).report
    assert rep["mask_source"] == "CAD silhouette" and rep["mask_other_objects"] == 0
    assert rep["masks_warning"] == SILHOUETTE_WARNING
    saved = json.loads((tmp_path / "silhouette" / "report.json").read_text())
    assert saved["masks_warning"] == SILHOUETTE_WARNING and saved["masks"] == "CAD silhouette at the initial pose"
    page = html.unescape((tmp_path / "silhouette" / "report.html").read_text())
    assert f"Warning: {SILHOUETTE_WARNING}" in page
    # the test can tell: without the box's pose its red is baked where it hid the bottle (measured: mean colour
    # (0.38, 0.01, 0.46), share 0.47)
    share = occluder_share(hidden_colours(tmp_path / "silhouette", bottle_only))
    assert share.mean() > 0.25, share.mean()
