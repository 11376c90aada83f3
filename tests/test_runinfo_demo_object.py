import json
from dataclasses import dataclass

import numpy as np

from texpose.data.demo_object import true_colour, write_demo_object
from texpose.geometry import MeshRaycaster, load_mesh, make_K, make_T
from texpose.runinfo import write_run_info


@dataclass
class _Cfg:
    lr: float = 1e-3
    sizes: tuple = (1, 2)


def test_run_info_has_config_seed_versions(tmp_path):
    p = write_run_info(tmp_path, "stage", _Cfg(), seed=7, extra={"note": "x"})
    d = json.loads(p.read_text())
    assert d["config"] == {"lr": 1e-3, "sizes": [1, 2]} and d["seed"] == 7 and d["note"] == "x"
    assert d["versions"]["numpy"].startswith("1.") and "torch" in d["versions"]


def test_demo_object_is_a_valid_bop_model(tmp_path):
    d = write_demo_object(tmp_path, seed=0, subdivisions=3)
    cad, gt = load_mesh(d.cad_path), load_mesh(d.gt_path)
    assert np.array_equal(cad.vertices, gt.vertices) and cad.trimesh.is_watertight
    assert 60 < cad.extent.max() < 120  # mm
    info = json.loads((d.models_dir / "models_info.json").read_text())["1"]
    assert abs(info["diameter"] - cad.diameter) < 1e-6
    # the true pattern is rich, the CAD colours are a poor, washed-out copy
    assert np.allclose(gt.vertex_colors, true_colour(gt.vertices), atol=1 / 255)
    err = np.abs(cad.vertex_colors - gt.vertex_colors).mean()
    assert err > 0.08
    assert gt.vertex_colors.std(0).mean() > 1.5 * cad.vertex_colors.std(0).mean()
    # visible from a camera: outward normals
    gb = MeshRaycaster(cad).render(make_T(np.eye(3), [0, 0, 300]), make_K(500, 500, 31.5, 31.5), 64, 64)
    assert gb.hit.sum() > 500 and (gb.normal_c[gb.hit][:, 2] < 0.3).all()
