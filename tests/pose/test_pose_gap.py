"""benchmarks/pose_gap.py: the same instances and boxes as four inputs (image, re-shaded, ray-cast, alone)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from texpose.data.bop import BopDataset
from texpose.pose.run import load_objects


def test_the_four_inputs_agree_where_they_should(load_script, tiny_bop, trained, tmp_path):
    gap = load_script("benchmarks/pose_gap.py")
    ds = BopDataset(tiny_bop)
    scene = ds.scene(0, "test")
    objs, casters = load_objects(ds, [1])
    banks, visib, ids = gap.instance_crops(ds, scene, objs[0], casters[0], 32, 1.5, None)
    assert set(banks) == {"image", "reshaded", "ray-cast", "unoccluded"} and len(visib) == len(ids) == 16
    img, resh, ray, alone = (banks[k] for k in ("image", "reshaded", "ray-cast", "unoccluded"))
    assert (img.fg == 255).all() and np.array_equal(img.T_m2c, alone.T_m2c)
    # the ray-cast object sits where the photo's object is: outside both, the re-shaded crop is the photo
    cover = alone.fg > 0
    assert np.array_equal(resh.rgb[~cover], img.rgb[~cover])
    diff = np.abs(resh.rgb.astype(int) - img.rgb.astype(int)).max(-1)
    inside = alone.fg == 255
    assert (diff[inside] > 0).mean() > 0.3  # inside it the object's shading changed (another light)
    # nothing occludes these objects: ray-cast over the photo and re-shaded are the same picture but for the
    # rim, where the ray-cast coverage and the mask's own edge differ by a fraction of a pixel
    off = np.abs(ray.rgb.astype(int) - resh.rgb.astype(int)).max(-1)
    assert np.array_equal(off[inside & (alone.fg == 255)] > 1, np.zeros_like(off[inside], bool)) or \
        (off > 1).mean() < 0.05
    # the whole benchmark on the small trained model: a table, gap.json and the figure
    _, ck, _, _ = trained
    assert gap.main([str(ck), "--dataset", str(tiny_bop), "--scene-id", "0", "--split", "test", "--obj-id", "1",
                     "--out", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "gap.json").read_text())
    assert set(rep["table"]) == set(banks) and rep["table"]["image"]["all"]["n"] == 16
    assert (tmp_path / "gap.png").stat().st_size > 10_000


def test_a_textured_model_draws_the_ray_cast_inputs(load_script, tiny_bop, trained, tmp_path):
    """--textured-model: the ray-cast inputs take that mesh's colours (a loop's baked texture), the labels stay
    the CAD model's; a model of another shape and a bad --emission are refused by name."""
    import trimesh

    gap = load_script("benchmarks/pose_gap.py")
    ds = BopDataset(tiny_bop)
    tm = trimesh.load(ds.model_path(1), process=False)
    red = tmp_path / "red.ply"
    trimesh.Trimesh(tm.vertices, tm.faces, process=False,
                    vertex_colors=np.tile(np.array([200, 0, 0, 255], np.uint8), (len(tm.vertices), 1))).export(red)
    _, ck, _, _ = trained
    base = [str(ck), "--dataset", str(tiny_bop), "--scene-id", "0", "--split", "test", "--obj-id", "1"]
    assert gap.main(base + ["--textured-model", str(red), "--emission", "1,1", "--out", str(tmp_path / "red")]) == 0
    rep = json.loads((tmp_path / "red" / "gap.json").read_text())
    assert rep["textured_model"] == str(red) and rep["emission"] == [1.0, 1.0]
    scene = ds.scene(0, "test")
    objs, casters = load_objects(ds, [1])
    from texpose.geometry.mesh import load_mesh
    from texpose.geometry.raycast import MeshRaycaster

    banks, _, _ = gap.instance_crops(ds, scene, objs[0], MeshRaycaster(load_mesh(red)), 32, 1.5, 4,
                                     box=objs[0].nocs, emission=(1.0, 1.0))
    alone = banks["unoccluded"]
    px = alone.rgb[alone.fg == 255]
    assert len(px) > 100 and px[:, 1:].max() < 30 and np.median(px[:, 0]) > 120  # unlit: the mesh's own red
    cad, _, _ = gap.instance_crops(ds, scene, objs[0], casters[0], 32, 1.5, 4)
    np.testing.assert_array_equal(cad["unoccluded"].T_m2c, alone.T_m2c)
    big = tmp_path / "big.ply"
    trimesh.Trimesh(tm.vertices * 1.1, tm.faces, process=False,
                    vertex_colors=np.tile(np.array([200, 0, 0, 255], np.uint8), (len(tm.vertices), 1))).export(big)
    with pytest.raises(SystemExit, match="bounds differ"):
        gap.main(base + ["--textured-model", str(big), "--out", str(tmp_path / "big")])
    with pytest.raises(SystemExit, match="--emission"):
        gap.main(base + ["--emission", "0.9,0.1", "--out", str(tmp_path / "em")])
