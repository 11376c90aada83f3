"""Materials: a UV-textured OBJ renders with its texture the right way up
(compared with the ray caster's texture lookup at pixel centres)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from texpose.data.io import read_mask, read_rgb
from texpose.geometry.mesh import load_mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.render.runner import run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender


def _textured_card(folder: Path) -> Path:
    """An 80x60 mm card; texture: left half red, right half blue, top quarter green."""
    V = np.array([[-40, -30, 0], [40, -30, 0], [40, 30, 0], [-40, 30, 0]], dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:, :32] = (220, 20, 20)
    tex[:, 32:] = (20, 20, 220)
    tex[:16] = (20, 220, 20)  # row 0 is v = 1: the top of the card (+y in the model)
    m = trimesh.Trimesh(V, F, process=False)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    p = folder / "card.obj"
    m.export(p)
    return p


# camera looking at the card from the front: model +y is image up (-v), model +x image right
CARD_R = np.diag([1.0, -1.0, -1.0])
CARD_K = [120.0, 0, 39.5, 0, 120.0, 29.5, 0, 0, 1]


def _render_card(folder, obj, material: dict, recipe: dict) -> tuple[np.ndarray, np.ndarray]:
    """One 80x60 Blender render of the card 200 mm in front of the camera: rgb (60, 80, 3)
    float and the visible mask (60, 80) bool."""
    (folder / "scene_gt.json").write_text(json.dumps(
        {"0": [{"cam_R_m2c": CARD_R.reshape(-1).tolist(), "cam_t_m2c": [0.0, 0.0, 200.0], "obj_id": 1}]}))
    (folder / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": CARD_K, "depth_scale": 1.0}}))
    job = job_from_dict({"objects": [{"path": str(obj), "obj_id": 1, "material": material}],
                         "out_dir": str(folder / "out"), "camera": {"width": 80, "height": 60},
                         "pose": {"kind": "list", "scene_gt": str(folder / "scene_gt.json"),
                                  "scene_camera": str(folder / "scene_camera.json")},
                         "recipe": recipe, "render": {"samples": 4, "threads": 1}})
    out = run_job(job.validate(), progress=False)
    chunk = out / "test" / "000000" if (out / "test").is_dir() else out / "train_pbr" / "000000"
    return (read_rgb(chunk / "rgb" / "000000.png").astype(float),
            read_mask(chunk / "mask_visib" / "000000_000000.png"))


def test_uv_texture_orientation(tmp_path):
    obj = _textured_card(tmp_path)
    mesh = load_mesh(obj)
    assert mesh.uv is not None and mesh.texture is not None
    rgb, m = _render_card(tmp_path, obj, {"kind": "texture"},
                          {"name": "black", "params": {"sun_strength": [0.0, 0.0]}})
    T = np.eye(4)
    T[:3, :3], T[2, 3] = CARD_R, 200.0
    gb = MeshRaycaster(mesh).render(T, np.array(CARD_K).reshape(3, 3), 60, 80)
    assert m.sum() > 1500 and (m == gb.hit).all()
    want = gb.color.argmax(-1)[m]
    got = rgb.argmax(-1)[m]
    assert (want == got).mean() > 0.97
    # the card spans x 16..63, y 12..47: green on top, red bottom-left, blue bottom-right
    assert (rgb[13:19, 20:60].argmax(-1) == 1).all()
    assert (rgb[25:46, 18:37].argmax(-1) == 0).all() and (rgb[25:46, 43:62].argmax(-1) == 2).all()


def test_unlit_share_shows_the_texture_under_any_light(tmp_path):
    """emission 1: the surface shows its texture as radiance, whatever the light (a dim HDRI
    here would leave a lit albedo at a fraction of its value)."""
    rgb, _ = _render_card(tmp_path, _textured_card(tmp_path), {"kind": "texture", "emission": [1.0, 1.0]},
                          {"name": "hdri", "params": {"strength": [0.2, 0.2]}})
    # inside the colour regions, away from their borders (the texture is linearly filtered)
    assert np.abs(rgb[13:17, 20:60] - (20, 220, 20)).max() <= 6
    assert np.abs(rgb[26:45, 19:36] - (220, 20, 20)).max() <= 6
    assert np.abs(rgb[26:45, 44:61] - (20, 20, 220)).max() <= 6
