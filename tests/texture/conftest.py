"""Shared fixtures for texture tests: a generated object with a known colour pattern,
"real" photos ray cast with that pattern, noisy poses, and one pretrained field."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from texpose.geometry.camera import make_K
from texpose.geometry.mesh import Mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.geometry.rotations import perturb_pose, random_rotations

torch.set_num_threads(1)

IMG_H, IMG_W = 120, 160
CAM_K = make_K(300.0, 300.0, 79.5, 59.5)


def true_colors(V: np.ndarray) -> np.ndarray:
    """The object's 'real' appearance: smooth bands of colour over the surface."""
    c = np.stack([0.5 + 0.4 * np.sin(V[:, 0] / 9.0), 0.5 + 0.4 * np.sin(V[:, 1] / 11.0 + 1.0),
                  0.5 + 0.4 * np.cos(V[:, 2] / 10.0)], 1)
    return np.clip(c, 0, 1).astype(np.float32)


def make_object() -> tuple[Mesh, Mesh]:
    """(CAD mesh with washed-out colours, same mesh with the true colours)."""
    tm = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    tm.vertices[:, 2] *= 0.8  # an ellipsoid: not rotation symmetric
    V, F = np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64)
    N = np.asarray(tm.vertex_normals, np.float64)
    real = true_colors(V)
    cad = np.repeat(0.35 + 0.3 * real.mean(1, keepdims=True), 3, 1).astype(np.float32)  # grey-ish CAD
    return Mesh(V, F, N, cad), Mesh(V, F, N, real)


def make_scene(n_images: int = 8, seed: int = 0, rot_deg: float = 2.0, lateral_mm: float = 1.0,
               depth_frac: float = 0.005):
    """Photos (uint8) of the true-colour object, GT poses and noisy poses."""
    rng = np.random.default_rng(seed)
    cad, real = make_object()
    caster = MeshRaycaster(real)
    Rs = random_rotations(rng, n_images)
    imgs, T_gt, T_noisy = [], [], []
    for R in Rs:
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [rng.uniform(-10, 10), rng.uniform(-10, 10), 400.0]
        gb = caster.render(T, CAM_K, IMG_H, IMG_W, with_color=True)
        bg = np.array([0.2, 0.3, 0.25], np.float32) + 0.05 * rng.standard_normal((IMG_H, IMG_W, 3)).astype(np.float32)
        img = np.where(gb.hit[..., None], gb.color * 0.9 + 0.05, bg)
        imgs.append((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8))
        T_gt.append(T)
        T_noisy.append(perturb_pose(T, rng, rot_deg, lateral_mm, depth_frac))
    return cad, real, imgs, T_gt, T_noisy


@pytest.fixture(scope="session")
def scene():
    return make_scene()


@pytest.fixture(scope="session")
def pretrained(scene):
    """A field pretrained briefly on the CAD (shared by the sampler and end-to-end tests)."""
    from texpose.texture.field import FieldConfig
    from texpose.texture.trainer import PretrainConfig, pretrain_geometry

    cad = scene[0]
    cfg = PretrainConfig(iters=250, rays=768, n_views=24, view_size=40, progress=False,
                         field=FieldConfig(geo_depth=4, geo_width=64, geo_skip=2, head_depth=2, head_width=64))
    return pretrain_geometry(cad, cfg)


def write_tiny_bop(scene, root, poses_path, n: int = 3):
    """A BOP dataset at ``root`` of the first ``n`` photos of the generated object (its true colours as
    the model) and their noisy poses at ``poses_path`` (scene_gt layout), for the learn-texture CLI."""
    from texpose.data.bop import CameraInfo, GTPose, SceneCamera, write_camera, write_scene_camera, write_scene_gt
    from texpose.data.io import write_image

    cad, real, imgs, T_gt, T_noisy = scene
    tm = trimesh.Trimesh(real.vertices, real.faces, vertex_colors=(real.vertex_colors * 255).astype(np.uint8),
                         process=False)
    (root / "models").mkdir(parents=True)
    tm.export(root / "models" / "obj_000001.ply")
    write_camera(root / "camera.json", CameraInfo(IMG_W, IMG_H, CAM_K[0, 0], CAM_K[1, 1], CAM_K[0, 2], CAM_K[1, 2]))
    sc = root / "test" / "000001"
    write_scene_camera(sc / "scene_camera.json", {i: SceneCamera(CAM_K) for i in range(n)})
    for i in range(n):
        write_image(sc / "rgb" / f"{i:06d}.png", imgs[i])
    write_scene_gt(poses_path, {i: [GTPose(1, T_noisy[i])] for i in range(n)})
    return root
