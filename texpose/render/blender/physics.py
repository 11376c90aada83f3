"""Blender's rigid-body world (Bullet) settling a physics scene: :func:`settle` is the planner's
:data:`texpose.render.physics.Settle`.

The bodies are simulated in a scene of their own (``texpose_physics``, removed afterwards), so the render scene
never holds a rigid-body world: convex-hull collision shapes of the bodies' hull vertices (BlenderProc's default;
a concave body may rest on its hull, 0-2 mm from its mesh, which the check allows as contact), the floor and the
four walls of the room as passive boxes. Bullet is deterministic for the same input in the same build, so the same
scene gives the same poses in every shard (checked by tests/render/test_physics.py).
"""
from __future__ import annotations

import bpy
import mathutils
import numpy as np

from ..physics import Body
from ..spec import PhysicsScenes
from .scene import mesh_from_arrays

MM = 1e-3
FPS = 24
#: Bullet's collision margin, m: at 0 convex hulls jitter and tunnel; BlenderProc uses 1 mm. Bodies then rest up
#: to ~2 margins from each other and the floor, inside the check's contact tolerance
MARGIN_M = 0.0005
LINEAR_DAMPING, ANGULAR_DAMPING = 0.1, 0.5  # Blender's defaults are 0.04 / 0.1
WALL_M = 0.2  # thickness of the floor and wall boxes


def _box(sc, vl, name: str, centre, size) -> bpy.types.Object:
    import trimesh

    m = trimesh.creation.box(np.asarray(size, float))
    ob = bpy.data.objects.new(name, mesh_from_arrays(name, m.vertices, m.faces))
    sc.collection.objects.link(ob)
    ob.matrix_world = mathutils.Matrix.Translation(tuple(float(c) for c in centre))
    _rigid(sc, vl, ob, "PASSIVE", "BOX")
    return ob


def _rigid(sc, vl, ob, kind: str, shape: str, friction: float = 0.6, restitution: float = 0.1) -> None:
    with bpy.context.temp_override(scene=sc, view_layer=vl, object=ob, active_object=ob, selected_objects=[ob]):
        bpy.ops.rigidbody.object_add(type=kind)
    rb = ob.rigid_body
    rb.collision_shape = shape
    rb.friction = friction
    rb.restitution = restitution
    rb.use_margin = True
    rb.collision_margin = MARGIN_M


def settle(bodies: list[Body], spec: PhysicsScenes) -> tuple[list[np.ndarray], int]:
    """Simulate ``bodies`` from their ``T_m2w`` until at rest (``spec.rest_mm`` / ``rest_deg`` over
    ``spec.check_frames`` frames) or for ``spec.max_frames`` frames; returns their final poses (mm) and the
    frames simulated."""
    sc = bpy.data.scenes.new("texpose_physics")
    vl = sc.view_layers[0]
    try:
        with bpy.context.temp_override(scene=sc, view_layer=vl):
            bpy.ops.rigidbody.world_add()
        w = sc.rigidbody_world
        w.substeps_per_frame = int(spec.substeps)
        w.solver_iterations = int(spec.solver_iterations)
        w.point_cache.frame_start = 1
        w.point_cache.frame_end = int(spec.max_frames) + 1
        sc.render.fps = FPS
        sc.frame_start, sc.frame_end = 1, int(spec.max_frames) + 1
        h, H, t = spec.room_half_mm * MM, spec.room_height_mm * MM, WALL_M
        _box(sc, vl, "phys_floor", (0, 0, -t / 2), (2 * h + 2 * t, 2 * h + 2 * t, t))
        for k, (cx, cy, sx, sy) in enumerate(((h + t / 2, 0, t, 2 * h), (-h - t / 2, 0, t, 2 * h),
                                               (0, h + t / 2, 2 * h, t), (0, -h - t / 2, 2 * h, t))):
            _box(sc, vl, f"phys_wall{k}", (cx, cy, H / 2), (sx, sy, H))
        obs = []
        for k, b in enumerate(bodies):
            # the hull's vertices alone: Bullet builds the convex-hull shape from them
            ob = bpy.data.objects.new(f"phys_body{k}", mesh_from_arrays(f"phys_body{k}", b.hull * MM,
                                                                        np.zeros((0, 3), np.int32)))
            sc.collection.objects.link(ob)
            M = np.array(b.T_m2w, float).copy()
            M[:3, 3] *= MM
            ob.matrix_world = mathutils.Matrix(M.tolist())
            _rigid(sc, vl, ob, "ACTIVE", "CONVEX_HULL", spec.friction, spec.restitution)
            # Bullet has no rolling resistance: without damping a sphere or a cylinder on its side rolls on
            # until a wall stops it, and the scene never comes to rest
            ob.rigid_body.linear_damping = LINEAR_DAMPING
            ob.rigid_body.angular_damping = ANGULAR_DAMPING
            # the same density for every body (water-like, 1 g/cm^3): heavy things push light ones, as in a box
            vol = max(float(abs(b.mesh.convex_hull.volume)) * 1e-9, 1e-7)
            ob.rigid_body.mass = 1000.0 * vol
            obs.append(ob)

        def poses() -> list[np.ndarray]:
            out = []
            for ob in obs:
                M = np.array(ob.matrix_world, float)
                M[:3, 3] /= MM
                out.append(M)
            return out

        def moved(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
            for A, B, body in zip(a, b, bodies):
                d = np.abs((body.hull @ A[:3, :3].T + A[:3, 3]) - (body.hull @ B[:3, :3].T + B[:3, 3])).max()
                ang = np.degrees(np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)))
                if d > spec.rest_mm or ang > spec.rest_deg:
                    return True
            return False

        frame, last = 1, None
        sc.frame_set(1)
        while frame < spec.max_frames + 1:
            frame = min(frame + spec.check_frames, spec.max_frames + 1)
            for f in range(frame - spec.check_frames + 1, frame + 1):
                if f >= 2:
                    sc.frame_set(f)
            now = poses()
            if last is not None and not moved(last, now):
                break
            last = now
        final = poses()
        for M in final:  # Bullet's float32 rotations: orthonormalise, so the saved pose is a rigid motion
            U, _, Vt = np.linalg.svd(M[:3, :3])
            M[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
        return final, int(frame)
    finally:  # nothing of the simulation stays in the file: the render scene and every shard see the same data
        w = sc.rigidbody_world
        extra = [c for c in (getattr(w, "collection", None), getattr(w, "constraints", None)) if c is not None]
        for ob in list(sc.collection.objects):
            me = ob.data
            bpy.data.objects.remove(ob, do_unlink=True)
            if me is not None and me.users == 0:
                bpy.data.meshes.remove(me)
        bpy.data.scenes.remove(sc)
        for c in extra:
            bpy.data.collections.remove(c)
