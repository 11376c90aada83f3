"""Physics scenes without Blender: what is dropped (:func:`drop_bodies`), and the check of where it came to rest
(:func:`check_settled`). The simulation itself is Blender's rigid-body world, in the bpy adapter
(:mod:`texpose.render.blender.physics`), handed to the planner as a :data:`Settle` function.

World frame of a physics scene: the floor is the plane z = 0 (mm), up = +z, the room is centred on the origin.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import trimesh

from .spec import JobError, PhysicsScenes

#: shapes of the distractor primitives (the Blender scene builds the same meshes from :func:`primitive_trimesh`)
SHAPES = ("cube", "sphere", "cylinder", "cone", "torus")


def primitive_trimesh(shape: str) -> trimesh.Trimesh:
    """A unit-size (1 across) primitive centred on its box, as the Blender scene renders it (scaled by size)."""
    if shape == "cube":
        m = trimesh.creation.box((1, 1, 1))
    elif shape == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    elif shape == "cylinder":
        m = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=24)
    elif shape == "cone":
        m = trimesh.creation.cone(radius=0.5, height=1.0, sections=24)
        m.apply_translation((0, 0, -0.5))
    elif shape == "torus":
        m = trimesh.creation.torus(major_radius=0.35, minor_radius=0.15)
    else:
        raise ValueError(f"unknown primitive shape {shape!r}")
    return m


@dataclass
class Body:
    """One rigid body of a scene: a job object (``obj_index`` >= 0) or a distractor primitive (``shape``,
    ``size_mm``). ``mesh``: its surface in its own frame (mm); ``T_m2w``: (4, 4) pose, mm."""

    mesh: trimesh.Trimesh
    T_m2w: np.ndarray
    obj_index: int = -1
    shape: str | None = None
    size_mm: float = 0.0
    material: dict = field(default_factory=dict)  # a primitive's random PBR material (colour, roughness, metallic)

    @property
    def hull(self) -> np.ndarray:
        """(N, 3) convex-hull vertices, mm (what the simulation collides)."""
        return np.asarray(self.mesh.convex_hull.vertices)

    def radius(self) -> float:
        c = (self.mesh.bounds[0] + self.mesh.bounds[1]) / 2
        return float(np.linalg.norm(self.mesh.vertices - c, axis=1).max())


#: ``settle(bodies, spec) -> (T_m2w of each body after the simulation, frames simulated)``
Settle = Callable[[list[Body], PhysicsScenes], tuple[list[np.ndarray], int]]


def _rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def drop_bodies(meshes: dict[int, trimesh.Trimesh], spec: PhysicsScenes, rng: np.random.Generator) -> list[Body]:
    """The bodies of one scene at their starting poses: ``spec.targets`` of the job's objects (``meshes``: by
    obj_index, mm) without repetition and ``spec.primitives`` primitives, at random rotations over the drop
    square, stacked upwards so that no two bounding spheres overlap (the simulation starts free of contacts)."""
    n_t = min(int(rng.integers(spec.targets[0], spec.targets[1] + 1)), len(meshes))
    n_p = int(rng.integers(spec.primitives[0], spec.primitives[1] + 1))
    idx = [int(i) for i in rng.choice(sorted(meshes), n_t, replace=False)]
    bodies = [Body(meshes[i], np.eye(4), obj_index=i) for i in idx]
    for _ in range(n_p):
        shape = SHAPES[int(rng.integers(len(SHAPES)))]
        size = float(rng.uniform(*spec.primitive_size_mm))
        m = primitive_trimesh(shape)
        m.apply_scale(size)
        mat = {"color": [float(x) for x in rng.uniform(0.05, 0.95, 3)],
               "roughness": float(rng.uniform(0.1, 1.0)), "metallic": float(rng.uniform(0.0, 0.5))}
        bodies.append(Body(m, np.eye(4), shape=shape, size_mm=size, material=mat))
    order = rng.permutation(len(bodies))
    placed: list[tuple[np.ndarray, float]] = []
    for k in order:
        b = bodies[k]
        R = _rotation(rng)
        c_local = (b.mesh.bounds[0] + b.mesh.bounds[1]) / 2
        r = b.radius()
        xy = rng.uniform(-spec.drop_area_mm, spec.drop_area_mm, 2)
        z = r + float(rng.uniform(*spec.drop_height_mm))
        centre = np.array([xy[0], xy[1], z])
        for _ in range(1000):  # raise it until it is clear of everything placed so far
            clash = [(c, rr) for c, rr in placed if np.linalg.norm(c - centre) < r + rr + 1.0]
            if not clash:
                break
            centre[2] = max(c[2] + rr for c, rr in clash) + r + 1.0
        placed.append((centre.copy(), r))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = centre - R @ c_local
        b.T_m2w = T
    return bodies


def _world_points(b: Body, T: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Surface samples and hull vertices of body ``b`` at pose ``T``, world mm."""
    pts, _ = trimesh.sample.sample_surface(b.mesh, n, seed=seed)
    P = np.concatenate([np.asarray(pts), b.hull])
    return P @ T[:3, :3].T + T[:3, 3]


@dataclass
class SettleReport:
    """The check of one settled scene: ``kept`` body indices (inside the room), ``removed`` (fell out),
    ``max_penetration_mm`` over all pairs (mesh surfaces, not collision shapes), ``unsupported`` body
    indices (neither on the floor nor touching another body), ``frames`` simulated."""

    kept: list[int]
    removed: list[int]
    max_penetration_mm: float
    unsupported: list[int]
    frames: int
    pairs: list[tuple[int, int, float]] = field(default_factory=list)  # (i, j, depth) of every checked pair
    attempt: int = 0  # drops that failed the check before this one (settle_scene)

    @property
    def ok(self) -> bool:
        return not self.unsupported

    def to_dict(self) -> dict:
        return {"kept": self.kept, "removed": self.removed, "max_penetration_mm": self.max_penetration_mm,
                "unsupported": self.unsupported, "frames": self.frames, "attempt": self.attempt}


def check_settled(bodies: list[Body], poses: list[np.ndarray], spec: PhysicsScenes, frames: int = 0,
                  samples: int = 3000, seed: int = 0) -> SettleReport:
    """Where the bodies came to rest, checked on their meshes: bodies whose centre left the room (or sank below
    the floor) are removed; for every pair of the others whose boxes come within ``spec.contact_mm``, the
    penetration depth is the largest distance from a surface point of one inside the other to the other's
    surface (``samples`` surface points and the hull vertices per body; the distance to a dense sampling of
    the other's surface, which overestimates it by at most the sampling's spacing); a body is supported when
    its lowest point is within ``contact_mm`` of the floor or a surface point within ``contact_mm`` of another
    body."""
    from scipy.spatial import cKDTree

    half = spec.room_half_mm
    kept, removed = [], []
    for k, (b, T) in enumerate(zip(bodies, poses)):
        c = T[:3, :3] @ ((b.mesh.bounds[0] + b.mesh.bounds[1]) / 2) + T[:3, 3]
        (kept if (abs(c[0]) < half and abs(c[1]) < half and c[2] > -spec.contact_mm) else removed).append(k)
    pts = {k: _world_points(bodies[k], poses[k], samples, seed + k) for k in kept}
    dense = {k: _world_points(bodies[k], poses[k], 20 * samples, seed + 1000 + k) for k in kept}
    trees = {k: cKDTree(dense[k]) for k in kept}
    lo = {k: pts[k].min(0) for k in kept}
    hi = {k: pts[k].max(0) for k in kept}
    touching = {k: lo[k][2] <= spec.contact_mm for k in kept}
    worst, pairs = 0.0, []
    for a_i, i in enumerate(kept):
        for j in kept[a_i + 1:]:
            if (lo[i] > hi[j] + spec.contact_mm).any() or (lo[j] > hi[i] + spec.contact_mm).any():
                continue
            depth, gap = 0.0, np.inf
            for a, b in ((i, j), (j, i)):
                d, _ = trees[b].query(pts[a])
                gap = min(gap, float(d.min()))
                # inside b: its mesh in its own frame contains the point taken back into that frame
                Tb = poses[b]
                local = (pts[a] - Tb[:3, 3]) @ Tb[:3, :3]
                inside = bodies[b].mesh.contains(local)
                if inside.any():
                    depth = max(depth, float(d[inside].max()))
            pairs.append((i, j, depth))
            worst = max(worst, depth)
            if gap <= spec.contact_mm or depth > 0:
                touching[i] = touching[j] = True
    return SettleReport(kept, removed, worst, [k for k in kept if not touching[k]], frames, pairs)


def settle_scene(meshes: dict[int, trimesh.Trimesh], spec: PhysicsScenes, seed_seq: list[int],
                 settle: Settle | None) -> tuple[list[Body], list[np.ndarray], SettleReport]:
    """One physics scene: drop, simulate with ``settle``, check; a scene that fails the check (a body
    interpenetrating another deeper than ``spec.max_penetration_mm``, or one neither on the floor nor on
    another body) is dropped again from the next draw, up to ``spec.attempts`` times. Returns the bodies kept,
    their settled poses and the report."""
    if settle is None:
        raise JobError("pose.kind 'physics': the scenes need Blender's rigid-body simulation; render them with "
                       "texpose render (the Blender worker), not from a planner without it")
    why = ""
    for attempt in range(spec.attempts):
        rng = np.random.default_rng(np.random.SeedSequence([*seed_seq, attempt]))
        bodies = drop_bodies(meshes, spec, rng)
        poses, frames = settle(bodies, spec)
        rep = check_settled(bodies, poses, spec, frames)
        rep.attempt = attempt
        if rep.ok and rep.max_penetration_mm <= spec.max_penetration_mm and any(
                bodies[k].obj_index >= 0 for k in rep.kept):
            return [bodies[k] for k in rep.kept], [poses[k] for k in rep.kept], rep
        why = (f"max penetration {rep.max_penetration_mm:.2f} mm (limit {spec.max_penetration_mm}), "
               f"{len(rep.unsupported)} unsupported, {len(rep.removed)} fell out")
    raise JobError(f"physics scene {seed_seq}: no settled scene passed the checks in {spec.attempts} attempts "
                   f"(last: {why}); raise pose.physics.max_frames or substeps, or lower drop_height_mm")
