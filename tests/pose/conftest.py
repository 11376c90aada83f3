"""Fixtures of the pose tests: a generated textured object, a tiny BOP dataset of it
(ray-cast images with exact GT), LM-O paths. Everything small: 1 core, seconds."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

LMO = (Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "lmo").resolve()
TINY_K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
TINY_HW = (120, 160)

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    assert (LMO / "models" / "obj_000009.ply").is_file(), f"LM-O data missing at {LMO}"
    return LMO


def make_textured_trimesh() -> trimesh.Trimesh:
    """An asymmetric, vertex-coloured object in mm: a box with a bar on one side; colour
    varies smoothly with position (so the pose is observable from the colours)."""
    a = trimesh.creation.box((60.0, 40.0, 30.0))
    b = trimesh.creation.box((20.0, 20.0, 40.0))
    b.apply_translation((25.0, 10.0, 30.0))
    m = trimesh.util.concatenate([a, b])
    m = m.subdivide().subdivide()
    v = np.asarray(m.vertices)
    col = np.stack([0.5 + 0.5 * np.sin(v[:, 0] / 12.0), 0.5 + 0.5 * np.cos(v[:, 1] / 9.0),
                    0.5 + 0.5 * np.sin(v[:, 2] / 7.0 + 1.0)], 1)
    m.visual.vertex_colors = np.concatenate([(col * 230 + 20).astype(np.uint8),
                                             np.full((len(v), 1), 255, np.uint8)], 1)
    return m


@pytest.fixture(scope="session")
def textured_mesh(tmp_path_factory):
    from texpose.geometry.mesh import load_mesh

    d = tmp_path_factory.mktemp("pose_model")
    p = d / "obj_000001.ply"
    make_textured_trimesh().export(p)
    return load_mesh(p)


def tiny_synth_config():
    from texpose.pose.synth import SynthConfig

    return SynthConfig(width=TINY_HW[1], height=TINY_HW[0], fx=TINY_K[0, 0], fy=TINY_K[1, 1], cx=TINY_K[0, 2],
                       cy=TINY_K[1, 2], depth_mm=(350.0, 550.0), image_margin=0.3, views="upper",
                       elevation_deg=(20.0, 70.0), roll_deg=20.0)


@pytest.fixture(scope="session")
def tiny_bop(tmp_path_factory) -> Path:
    """BOP dataset: models/obj_000001.ply + models_info, test/000000 with 16 ray-cast
    160x120 images (object on a noise background, exact scene_gt / scene_gt_info)."""
    from texpose.data.bop import (GTPose, ModelInfo, SceneCamera, write_models_info, write_scene_camera,
                                  write_scene_gt, write_scene_gt_info)
    from texpose.data.gt_masks import compute_image_masks
    from texpose.data.io import write_image
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster
    from texpose.pose.synth import sample_pose

    root = tmp_path_factory.mktemp("tiny_bop")
    (root / "models").mkdir()
    make_textured_trimesh().export(root / "models" / "obj_000001.ply")
    mesh = load_mesh(root / "models" / "obj_000001.ply")
    write_models_info(root / "models" / "models_info.json",
                      {1: ModelInfo(1, mesh.diameter, mesh.bbox_min, mesh.extent)})
    caster = MeshRaycaster(mesh)
    rng = np.random.default_rng(7)
    scene = root / "test" / "000000"
    cams, gts, infos = {}, {}, {}
    H, W = TINY_HW
    cfg = tiny_synth_config()
    for im in range(16):
        T = sample_pose(rng, cfg)
        gb = caster.render(T, TINY_K, H, W)
        bg = rng.uniform(0, 1, (H // 8, W // 8, 3))
        bg = np.kron(bg, np.ones((8, 8, 1)))
        shade = 0.4 + 0.6 * np.clip(-gb.normal_c[..., 2], 0, 1)
        img = np.where(gb.hit[..., None], gb.color * shade[..., None], bg)
        write_image(scene / "rgb" / f"{im:06d}.png", (img * 255).astype(np.uint8))
        ms = compute_image_masks({1: caster}, [1], [T], TINY_K, H, W)
        write_image(scene / "mask_visib" / f"{im:06d}_000000.png", ms[0].mask_visib.astype(np.uint8) * 255)
        cams[im] = SceneCamera(TINY_K.copy(), 1.0)
        gts[im] = [GTPose(1, T)]
        infos[im] = [ms[0].info]
    write_scene_camera(scene / "scene_camera.json", cams)
    write_scene_gt(scene / "scene_gt.json", gts)
    write_scene_gt_info(scene / "scene_gt_info.json", infos)
    return root


@pytest.fixture(scope="session")
def trained(tiny_bop, tmp_path_factory):
    """A model trained for 300 iterations on ray-cast crops of the tiny object (~30 s on one core):
    (trainer, checkpoint path, dataset, mesh)."""
    from texpose.data.bop import BopDataset
    from texpose.geometry.mesh import load_mesh
    from texpose.pose.config import PoseModelConfig, PoseTrainConfig
    from texpose.pose.objects import ObjectModel
    from texpose.pose.synth import synth_crops
    from texpose.pose.train import PoseTrainer

    mesh = load_mesh(tiny_bop / "models" / "obj_000001.ply")
    ds = BopDataset(tiny_bop)
    obj = ObjectModel.from_mesh(1, mesh, ds.models_info[1])
    bank = synth_crops(mesh, 400, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), batch_size=16, iterations=300,
                          threads=1, seed=0)
    out = tmp_path_factory.mktemp("pose_run")
    tr = PoseTrainer(cfg, [obj], bank, out, progress=False)
    return tr, tr.train(), ds, mesh
