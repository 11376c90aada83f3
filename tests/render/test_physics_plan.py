"""Physics scenes without Blender: the drops, the check of the settled poses on the meshes, the retries, the
planner's views of a settled scene and the job checks (the simulation itself: tests/render/test_physics.py)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from texpose.render.physics import Body, check_settled, drop_bodies, primitive_trimesh, settle_scene
from texpose.render.plan import Planner
from texpose.render.spec import JobError, PhysicsScenes, job_from_dict


def _boxes(*sizes) -> dict[int, trimesh.Trimesh]:
    return {i: trimesh.creation.box((s, s, s)) for i, s in enumerate(sizes)}


def _at(T_xyz, R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = T_xyz
    if R is not None:
        T[:3, :3] = R
    return T


def on_the_floor(bodies: list[Body], spec: PhysicsScenes) -> tuple[list[np.ndarray], int]:
    """A stand-in for Blender: the bodies side by side on the floor, 20 mm apart, unrotated."""
    out, x = [], -200.0
    for b in bodies:
        lo, hi = b.mesh.bounds
        out.append(_at([x - lo[0], -(lo[1] + hi[1]) / 2, -lo[2]]))
        x += hi[0] - lo[0] + 20.0
    return out, 1


def test_drops_are_seeded_apart_and_above_the_floor():
    meshes, spec = _boxes(40, 60, 80), PhysicsScenes(targets=(2, 3), primitives=(1, 4))
    a = drop_bodies(meshes, spec, np.random.default_rng(5))
    b = drop_bodies(meshes, spec, np.random.default_rng(5))
    assert [x.obj_index for x in a] == [x.obj_index for x in b]
    assert all(np.array_equal(x.T_m2w, y.T_m2w) for x, y in zip(a, b))
    targets = [x for x in a if x.obj_index >= 0]
    assert 2 <= len(targets) <= 3 and len({x.obj_index for x in targets}) == len(targets)  # no repetition
    assert 1 <= len(a) - len(targets) <= 4 and all(x.shape in ("cube", "sphere", "cylinder", "cone", "torus")
                                                   for x in a if x.obj_index < 0)
    centres = []
    for x in a:
        c = x.T_m2w[:3, :3] @ x.mesh.bounds.mean(0) + x.T_m2w[:3, 3]
        pts = x.mesh.vertices @ x.T_m2w[:3, :3].T + x.T_m2w[:3, 3]
        assert pts[:, 2].min() >= spec.drop_height_mm[0] - 1e-6  # dropped from above the floor
        assert np.abs(c[:2]).max() <= spec.drop_area_mm + 1e-6
        centres.append((c, x.radius()))
    for i, (c, r) in enumerate(centres):  # the simulation starts free of contacts
        for c2, r2 in centres[i + 1:]:
            assert np.linalg.norm(c - c2) >= r + r2


def test_the_check_measures_penetration_support_and_escape_on_the_meshes():
    spec = PhysicsScenes()
    cube = trimesh.creation.box((50, 50, 50))
    bodies = [Body(cube, np.eye(4), obj_index=0), Body(cube.copy(), np.eye(4), obj_index=1),
              Body(cube.copy(), np.eye(4), obj_index=2), Body(cube.copy(), np.eye(4), obj_index=3)]
    # 0 on the floor; 1 sunk 3 mm into 0's side; 2 resting on 0; 3 floating 30 mm up, far off
    poses = [_at([0, 0, 25]), _at([47, 0, 25]), _at([0, 0, 75]), _at([400, 0, 55])]
    rep = check_settled(bodies, poses, spec)
    assert rep.kept == [0, 1, 2, 3] and rep.removed == []
    assert 2.5 <= rep.max_penetration_mm <= 3.6  # the sampled estimate overshoots by at most its spacing
    depth = {(i, j): d for i, j, d in rep.pairs}
    assert depth[(0, 2)] < 0.5 and (0, 3) not in depth  # touching, not inside; far apart: not compared
    assert rep.unsupported == [3]
    # out of the room: removed, not checked
    rep = check_settled(bodies[:2], [_at([0, 0, 25]), _at([spec.room_half_mm + 100, 0, 25])], spec)
    assert rep.removed == [1] and rep.kept == [0] and rep.ok


def test_a_scene_that_fails_is_dropped_again_and_then_refused():
    meshes, spec = _boxes(50, 50), PhysicsScenes(targets=(2, 2), primitives=(0, 0), attempts=2)
    calls = []

    def overlapping(bodies, spec):
        calls.append(1)
        return [_at([0, 0, 25]), _at([10, 0, 25])][:len(bodies)], 7

    with pytest.raises(JobError, match=r"no settled scene passed the checks in 2 attempts .*penetration"):
        settle_scene(meshes, spec, [1, 2, 3], overlapping)
    assert len(calls) == 2
    with pytest.raises(JobError, match="Blender's rigid-body simulation"):
        settle_scene(meshes, spec, [1, 2, 3], None)
    kept, poses, rep = settle_scene(meshes, spec, [1, 2, 3], on_the_floor)
    assert len(kept) == 2 and rep.max_penetration_mm == 0 and rep.ok


def _job(lmo_root, tmp_path, **pose):
    objs = [{"path": str(lmo_root / "models" / f"obj_{o:06d}.ply"), "obj_id": o} for o in (1, 5, 9)]
    d = {"objects": objs, "out_dir": str(tmp_path / "out"), "num_frames": 6, "seed": 4,
         "camera": {"width": 160, "height": 120, "cam_K": [143.0, 0.0, 80.0, 0.0, 143.0, 60.0, 0.0, 0.0, 1.0]},
         "pose": {"kind": "physics", "random": {"distance_mm": [550.0, 1250.0], "elevation_deg": [20.0, 80.0]},
                  "physics": {"views_per_scene": 3, "targets": [2, 3], "primitives": [1, 3], **pose}},
         "recipe": {"name": "physics"}}
    return job_from_dict(d).validate()


def test_views_of_a_settled_scene(lmo_root, tmp_path):
    job = _job(lmo_root, tmp_path)
    pl = Planner(job, settle=on_the_floor)
    plans = [pl.frame(f) for f in range(6)]
    again = Planner(job, settle=on_the_floor).frame(4)
    assert np.array_equal(again.T_w2c, plans[4].T_w2c) and again.scene == plans[4].scene
    ph = job.pose.physics
    for p in plans:
        sc = p.scene
        assert sc["physics"]["scene"] == p.frame // 3 and sc["physics"]["max_penetration_mm"] == 0
        # the room is the simulation's: floor at z = 0, walls at +-room_half_mm
        floor = next(r for r in sc["room"] if r["name"] == "floor")
        assert abs(np.array(floor["T"])[2, 3]) < 1e-9 and floor["size_mm"] == [2 * ph.room_half_mm] * 2
        eye = np.linalg.inv(p.T_w2c)[:3, 3]
        assert np.abs(eye[:2]).max() < ph.room_half_mm and 0 < eye[2] < ph.room_height_mm
        # the looked-at target is in front of the camera and in the image
        z = (p.T_m2c(0) @ np.append(pl.radius[p.instances[0].obj_index][0], 1))[2]
        assert z > 0
        assert len(sc["distractors"]) >= 1 and all(not d["occluder"] for d in sc["distractors"])
    # the views of one scene share its bodies, poses and look; the next scene differs
    for a, b in ((0, 1), (0, 2), (3, 5)):
        pa, pb = plans[a], plans[b]
        assert sorted(i.obj_id for i in pa.instances) == sorted(i.obj_id for i in pb.instances)
        ta = {i.obj_id: i.T_m2w for i in pa.instances}
        assert all(np.array_equal(ta[i.obj_id], i.T_m2w) for i in pb.instances)
        assert pa.scene["room"] == pb.scene["room"] and pa.scene["distractors"] == pb.scene["distractors"]
        assert not np.array_equal(pa.T_w2c, pb.T_w2c)
    assert plans[0].scene["room"] != plans[3].scene["room"]


def test_physics_jobs_are_checked(lmo_root, tmp_path):
    with pytest.raises(JobError, match="physics poses need the physics recipe"):
        d = _job(lmo_root, tmp_path).to_dict()
        d["recipe"]["name"] = "room"
        job_from_dict(d).validate()
    with pytest.raises(JobError) as e:
        _job(lmo_root, tmp_path, targets=[0, 2], primitives=[0, 20], drop_area_mm=2000.0, max_frames=0)
    msg = str(e.value)
    for part in ("pose.physics.targets", "pose.physics.primitives", "room_half_mm", "pose.physics.max_frames"):
        assert part in msg, part
    with pytest.raises(JobError, match="does not fit in the room"):
        _job(lmo_root, tmp_path, room_half_mm=1000.0, drop_area_mm=100.0)


def test_primitives_are_unit_sized():
    for s in ("cube", "sphere", "cylinder", "cone", "torus"):
        ext = primitive_trimesh(s).extents
        assert ext.max() == pytest.approx(1.0, abs=1e-6) and primitive_trimesh(s).is_watertight


def test_the_guides_physics_job_is_valid(lmo_root):
    """docs/guide.md's example job validates as written (its paths relative to LM-O's folder)."""
    import json
    import re
    from pathlib import Path

    guide = (Path(__file__).resolve().parents[2] / "docs" / "guide.md").read_text()
    block = re.search(r"\*\*Physics scenes\*\*.*?```json\n(.*?)```", guide, re.S).group(1)
    job = job_from_dict(json.loads(block), base_dir=lmo_root).validate()
    assert job.pose.kind == "physics" and job.recipe.name == "physics" and len(job.objects) == 2
