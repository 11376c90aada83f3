"""Physics scenes rendered by Blender: objects dropped with its rigid-body world onto the room's floor, checked
again from the saved labels (no interpenetration over 1 mm, everything supported), exact labels, and the same
bytes from one process and from shards that split a scene."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from texpose.data.bop import read_scene_gt, read_scene_gt_info
from texpose.data.io import read_image, read_json, read_mask
from texpose.render.physics import Body, check_settled, primitive_trimesh
from texpose.render.runner import run_job
from texpose.render.spec import PhysicsScenes, job_from_dict

pytestmark = pytest.mark.blender


def _files(root: Path) -> dict[str, bytes]:
    out = {}
    for chunk in sorted((root / "train_pbr").iterdir()):
        for kind in ("rgb", "depth", "mask_visib"):
            for p in sorted((chunk / kind).glob("*.png")):
                out[f"{kind}/{p.name}"] = p.read_bytes()
    return out


def test_physics_scenes(tiny_job, lmo_root, tmp_path):
    ids = (1, 5, 9)
    objs = [{"path": str(lmo_root / "models" / f"obj_{o:06d}.ply"), "obj_id": o} for o in ids]
    phys = {"views_per_scene": 3, "targets": [3, 3], "primitives": [2, 3], "max_frames": 120}
    d = tiny_job(objs, num_frames=4, name="one", recipe={"name": "physics"},
                 pose={"kind": "physics", "random": {"distance_mm": [500.0, 800.0], "elevation_deg": [30.0, 70.0]},
                       "physics": phys})
    out = run_job(job_from_dict(d).validate(), progress=False)
    chunk = out / "train_pbr" / "000000"
    gts, infos = read_scene_gt(chunk / "scene_gt.json"), read_scene_gt_info(chunk / "scene_gt_info.json")
    cams = json.loads((chunk / "scene_camera.json").read_text())
    assert sorted(gts) == [0, 1, 2, 3]
    meshes = {o: trimesh.load(lmo_root / "models" / f"obj_{o:06d}.ply", process=False) for o in ids}
    world = {}
    for im, gt in gts.items():
        rec = read_json(chunk / ".done" / f"{im:06d}.json")
        assert rec["scene"]["physics"]["scene"] == im // 3 and rec["scene"]["physics"]["max_penetration_mm"] <= 1.0
        c = cams[str(im)]
        T_w2c = np.eye(4)
        T_w2c[:3, :3], T_w2c[:3, 3] = np.reshape(c["cam_R_w2c"], (3, 3)), c["cam_t_w2c"]
        # the saved labels, taken back into the room's frame: the poses the simulation left
        bodies, poses = [], []
        for g in gt:
            bodies.append(Body(meshes[g.obj_id], np.eye(4), obj_index=ids.index(g.obj_id)))
            poses.append(np.linalg.inv(T_w2c) @ g.T_m2c)
        for p in rec["scene"]["distractors"]:
            m = primitive_trimesh(p["shape"])
            m.apply_scale(p["size_mm"])
            bodies.append(Body(m, np.eye(4), shape=p["shape"], size_mm=p["size_mm"]))
            poses.append(np.array(p["T"]))
        rep = check_settled(bodies, poses, PhysicsScenes(**phys))
        assert rep.removed == [] and rep.unsupported == [] and rep.max_penetration_mm <= 1.0, rep.to_dict()
        assert min((P @ np.c_[b.mesh.vertices, np.ones(len(b.mesh.vertices))].T)[2].min()
                   for b, P in zip(bodies, poses)) > -1.0  # nothing below the floor
        world[im] = {g.obj_id: P for g, P in zip(gt, poses)}
        # exact labels from the same render, as in every recipe
        ex = read_image(chunk / "depth" / f"{im:06d}.png")
        assert (ex > 0).all()  # a closed room: every pixel has depth
        for k, info in enumerate(infos[im]):
            mv, m = (read_mask(chunk / kind / f"{im:06d}_{k:06d}.png") for kind in ("mask_visib", "mask"))
            assert (mv & ~m).sum() <= 2 and info.px_count_visib == mv.sum()
    # one simulation per scene: its views agree on every pose to float precision
    for o in world[0]:
        assert np.abs(world[0][o][:3, 3] - world[1][o][:3, 3]).max() < 1e-3
    # shards that cut a scene in two give the same bytes as one process
    d3 = dict(d, out_dir=str(tmp_path / "three"), shards=3, workers=1)
    assert _files(run_job(job_from_dict(d3).validate(), progress=False)) == _files(out)


def test_the_benchmark_checks_scenes(tmp_path):
    """benchmarks/physics_scenes.py (in its own process: the tests never import bpy) on one scene."""
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, str(repo / "benchmarks" / "physics_scenes.py"), "--scenes", "1", "--frames",
                        "0", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads((tmp_path / "physics_scenes.json").read_text())["check"]
    assert rep["n"] == 1 and rep["accepted"] == 1 and rep["max_penetration_mm"] <= 1.0
    assert rep["scenes"][0]["drops"][0]["bodies"] >= 10  # the 8 models and 2-6 primitives
    assert "| 1 / 1 |" in r.stdout
