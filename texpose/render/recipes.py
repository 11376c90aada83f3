"""Scene recipes as data: load ``texpose/render/blender_scenes/<name>.json`` (package data) and
sample, with an explicit generator, the per-frame scene description (background, world light,
lights, room planes, distractors, occluders) as plain dicts for the Blender
adapter. No bpy here.

Frames: the world frame is given by the pose source (see :mod:`texpose.render.plan`);
``up`` is the world's up direction, lengths are mm.
"""
from __future__ import annotations

import importlib.resources
import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .spec import JobError, JobSpec

#: the built-in recipes: data files of this package (texpose/render/blender_scenes/, in the wheel too), found
#: through the import system, so an installed texpose reads its own copy wherever it lies
SCENES_DIR = importlib.resources.files("texpose.render") / "blender_scenes"
BUILTIN = ("black", "plain", "hdri", "images", "room", "physics")
#: distractors + occluders one frame may hold (the Blender scene's pool of primitives)
MAX_PRIMITIVES = 16
#: primitive parameters every recipe has unless its JSON sets them (the room's own are in room.json):
#: occluders in front of the first target; distractors scattered beside and behind the targets at
#: object scale (the room stands its own on the floor)
OCCLUDER_DEFAULTS = {"occluders": [0, 0], "occluder_size_mm": [15.0, 50.0], "occluder_depth_frac": [0.55, 0.85],
                     "occluder_offset_frac": [0.6, 1.4], "shapes": ["cube", "sphere", "cylinder", "cone", "torus"],
                     "distractors": [0, 0], "distractor_size_mm": [30.0, 160.0], "distractor_ring_mm": [60.0, 400.0],
                     "distractor_depth_mm": [-150.0, 300.0]}
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def bundled_hdris() -> list[Path]:
    """The real HDRIs shipped in the bpy wheel (found without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return []
    for loc in spec.submodule_search_locations:
        for d in sorted(Path(loc).glob("*/datafiles/studiolights/world")):
            return sorted(p for p in d.glob("*.exr"))
    return []


def load_recipe(name: str, overrides: dict | None = None) -> dict[str, Any]:
    """Recipe parameters: the JSON file of ``name`` (or a path to a .json that may
    name a ``base`` recipe) updated by ``overrides``; adds ``name`` (the base kind)."""
    if str(name).endswith(".json"):
        path = Path(name)
        if not path.is_file():
            raise JobError(f"{path}: recipe file not found")
        d = json.loads(path.read_text())
        base = d.pop("base", None)
        if base not in BUILTIN:
            raise JobError(f"{path}: a custom recipe needs \"base\": one of {BUILTIN}, got {base!r}")
        out = load_recipe(base)
        out.update(d)
    else:
        if name not in BUILTIN:
            raise JobError(f"recipe {name!r} unknown; choose one of {BUILTIN} or give a .json path")
        path = SCENES_DIR / f"{name}.json"
        if not path.is_file():
            raise JobError(f"{path}: recipe data not found (texpose/render/blender_scenes/ is missing from this "
                           "texpose installation: reinstall it)")
        out = {**OCCLUDER_DEFAULTS, **json.loads(path.read_text())}
        out["name"] = name
    if overrides:
        unknown = sorted(set(overrides) - set(out))
        if unknown:
            raise JobError(f"recipe {name}: unknown parameter(s) {unknown}; known: {sorted(out)}")
        out.update(overrides)
    n_prim = int(out.get("distractors", (0, 0))[1]) + int(out["occluders"][1])
    if n_prim > MAX_PRIMITIVES:
        raise JobError(f"recipe {name}: up to {n_prim} distractors + occluders per frame; at most {MAX_PRIMITIVES}")
    return out


@dataclass
class RecipeContext:
    """What the recipe sampler needs to know about the frame (all mm, world frame).

    targets: list of (centre (3,), radius) bounding spheres of the targets;
    cam_pos: camera centre; cam_axis: unit viewing direction; up: unit up vector;
    floor_h: height (along up) of the lowest target point;
    room_box: (half side, height) of a room centred on the world origin on the floor z = 0 (the physics
    scenes' simulated room), or None: the room is sized around the targets and the camera.
    """

    targets: list[tuple[np.ndarray, float]]
    cam_pos: np.ndarray
    cam_axis: np.ndarray
    up: np.ndarray
    floor_h: float
    room_box: tuple[float, float] | None = None


def _u(rng: np.random.Generator, r) -> float:
    lo, hi = float(r[0]), float(r[1])
    return float(rng.uniform(lo, hi)) if hi > lo else lo


def _n(rng: np.random.Generator, r) -> int:
    return int(rng.integers(int(r[0]), int(r[1]) + 1))


def _basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``up``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def _frame_T(origin: np.ndarray, z_axis: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """4x4 with given origin and local z axis (x as close to x_hint as possible)."""
    z = z_axis / np.linalg.norm(z_axis)
    x = x_hint - z * (x_hint @ z)
    if np.linalg.norm(x) < 1e-6:
        x, _ = _basis(z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, origin
    return T


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def _primitive(rng: np.random.Generator, shapes: list, pos: np.ndarray, size: float, occluder: bool) -> dict:
    """A randomly rotated primitive (distractor or occluder) at ``pos`` with random PBR material."""
    T = np.eye(4)
    T[:3, :3] = _random_rotation(rng)
    T[:3, 3] = pos
    return {"shape": shapes[int(rng.integers(len(shapes)))], "T": T.tolist(), "size_mm": size,
            "occluder": occluder, **_pbr(rng)}


def _pbr(rng: np.random.Generator) -> dict:
    return {"color": [float(x) for x in rng.uniform(0.05, 0.95, 3)],
            "roughness": float(rng.uniform(0.1, 1.0)), "metallic": float(rng.uniform(0.0, 0.5))}


def _lights(rng, params: dict, ctx: RecipeContext) -> list[dict]:
    """Point lights on the upper half-sphere around the targets, 0.8-2 m away."""
    out = []
    c0, r0 = ctx.targets[0]
    e1, e2 = _basis(ctx.up)
    for _ in range(_n(rng, params["lights"]["count"])):
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(np.radians(20), np.radians(80))
        d = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * ctx.up
        out.append({"type": "point", "location": (c0 + d * max(800.0, 4 * r0) * rng.uniform(1.0, 2.0)).tolist(),
                    "power_w": _u(rng, params["lights"]["power_w"]),
                    "color": [float(x) for x in rng.uniform(0.85, 1.0, 3)]})
    return out


def _pick_hdri(rng, hdris: list[Path]) -> str:
    if not hdris:
        raise JobError("no HDRI available: bpy's bundled HDRIs were not found and recipe.hdri is empty")
    return str(hdris[int(rng.integers(len(hdris)))])


def list_images(folder: Path, exts=IMAGE_EXTS) -> list[Path]:
    files = sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in exts and p.is_file())
    if not files:
        raise JobError(f"{folder}: no background images ({', '.join(exts)}) found")
    return files


def _occluders(rng, params: dict, ctx: RecipeContext, spheres: list[tuple[np.ndarray, float]]) -> list[dict]:
    """Primitives between the camera and the first target, offset sideways so that they cover part
    of it (LM-O-like occlusion); none that would intersect ``spheres`` (which grows) or the camera."""
    out = []
    c0, r0 = ctx.targets[0]
    view = c0 - ctx.cam_pos
    depth = float(np.linalg.norm(view))
    axis = view / depth
    s1v, _ = _basis(axis)
    s2v = np.cross(axis, s1v)
    for _ in range(_n(rng, params["occluders"])):
        size = _u(rng, params["occluder_size_mm"])
        f = _u(rng, params["occluder_depth_frac"])
        ang = rng.uniform(0, 2 * np.pi)
        lateral = _u(rng, params["occluder_offset_frac"]) * r0 * f
        pos = ctx.cam_pos + f * view + lateral * (np.cos(ang) * s1v + np.sin(ang) * s2v)
        if any(np.linalg.norm(pos - c) <= r + size * 0.87 for c, r in spheres) or f * depth < size:
            continue
        spheres.append((pos, size * 0.87))
        out.append(_primitive(rng, params["shapes"], pos, size, occluder=True))
    return out


def sample_scene(params: dict, job: JobSpec, ctx: RecipeContext, rng: np.random.Generator,
                 hdris: list[Path], images: list[Path] | None) -> dict:
    """The recipe part of a frame plan: ``{"background", "world", "lights", "room",
    "distractors"}`` as plain data (mm, world frame)."""
    kind = params["name"]
    scene: dict[str, Any] = {"recipe": kind, "lights": [], "room": [], "distractors": []}
    if kind in ("black", "plain"):
        col = params["background_color"]
        if params.get("random_background_color"):
            col = rng.uniform(0.0, 1.0, 3).tolist()
        scene["background"] = {"kind": "color", "color": [float(x) for x in col]}
        scene["world"] = {"kind": "uniform", "strength": _u(rng, params["ambient_strength"])}
        el = np.radians(_u(rng, params["sun_elevation_deg"]))
        az = rng.uniform(0, 2 * np.pi)
        e1, e2 = _basis(ctx.up)
        to_light = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * ctx.up
        scene["lights"].append({"type": "sun", "direction": (-to_light).tolist(),
                                "strength": _u(rng, params["sun_strength"])})
        scene["lights"] += _lights(rng, params, ctx)
    elif kind in ("hdri", "images"):
        scene["world"] = {"kind": "hdri", "path": _pick_hdri(rng, hdris),
                          "strength": _u(rng, params["strength"]),
                          "rotation_deg": _u(rng, params["rotation_deg"])}
        if kind == "hdri":
            scene["background"] = {"kind": "world" if params.get("background_visible", True) else "color",
                                   "color": [0.0, 0.0, 0.0]}
        else:
            if not images:
                raise JobError("recipe 'images' needs background images (recipe.images)")
            scene["background"] = {"kind": "image", "path": str(images[int(rng.integers(len(images)))]),
                                   "flip": bool(params.get("flip", True) and rng.random() < 0.5),
                                   "offset": rng.uniform(0, 1, 2).tolist()}
        scene["lights"] += _lights(rng, params, ctx)
    elif kind in ("room", "physics"):
        scene.update(_room(params, ctx, rng, hdris, images))
    else:  # pragma: no cover - load_recipe guards this
        raise JobError(f"recipe kind {kind!r} not implemented")
    # the room places its own (among its distractors); skipped at 0 so old plans keep their draws
    if kind not in ("room", "physics") and int(params["occluders"][1]) > 0:
        scene["distractors"] += _occluders(rng, params, ctx, list(ctx.targets))
    if kind not in ("room", "physics") and int(params["distractors"][1]) > 0:
        spheres = list(ctx.targets) + [(np.array(d["T"])[:3, 3], d["size_mm"] * 0.87) for d in scene["distractors"]]
        scene["distractors"] += _scattered(rng, params, ctx, spheres)
    return scene


def _scattered(rng, params: dict, ctx: RecipeContext, spheres: list[tuple[np.ndarray, float]]) -> list[dict]:
    """Distractor primitives floating beside and behind the targets (no floor to stand on): offset from a
    random target across the view by ``distractor_ring_mm`` and along it by ``distractor_depth_mm``, so
    that the detector sees object-sized clutter of every colour next to the objects; none intersecting
    ``spheres`` (which grows)."""
    out = []
    axis = ctx.cam_axis / np.linalg.norm(ctx.cam_axis)
    s1v, _ = _basis(axis)
    s2v = np.cross(axis, s1v)
    for _ in range(_n(rng, params["distractors"])):
        for _try in range(20):
            c, r = ctx.targets[int(rng.integers(len(ctx.targets)))]
            size = _u(rng, params["distractor_size_mm"])
            ang = rng.uniform(0, 2 * np.pi)
            lateral = r + size / 2 + _u(rng, params["distractor_ring_mm"])
            pos = c + lateral * (np.cos(ang) * s1v + np.sin(ang) * s2v) + _u(rng, params["distractor_depth_mm"]) * axis
            in_front = float((pos - ctx.cam_pos) @ axis) > size
            if in_front and all(np.linalg.norm(pos - q) > rq + size * 0.87 for q, rq in spheres):
                break
        else:
            continue
        spheres.append((pos, size * 0.87))
        out.append(_primitive(rng, params["shapes"], pos, size, occluder=False))
    return out


def _room(params: dict, ctx: RecipeContext, rng, hdris, images) -> dict:
    up = ctx.up
    e1, e2 = _basis(up)
    pts = [c for c, _ in ctx.targets] + [ctx.cam_pos]
    rad = max(r for _, r in ctx.targets)
    P = np.array(pts)
    a1, a2 = P @ e1, P @ e2
    margin = _u(rng, params["room_margin_mm"]) + rad
    lo1, hi1 = a1.min() - margin, a1.max() + margin
    lo2, hi2 = a2.min() - margin, a2.max() + margin
    floor_h = ctx.floor_h
    cam_h = float(ctx.cam_pos @ up)
    ceil_h = max(cam_h, floor_h + 2 * rad) + _u(rng, params["room_margin_mm"])
    if ctx.room_box is not None:  # the simulated room: its planes are where the bodies collided with them
        half, height = ctx.room_box
        lo1 = lo2 = -half
        hi1 = hi2 = half
        floor_h, ceil_h = 0.0, height
    planes = []
    c1, c2 = (lo1 + hi1) / 2, (lo2 + hi2) / 2
    s1, s2, sh = hi1 - lo1, hi2 - lo2, ceil_h - floor_h

    def plane(name, origin, normal, x_hint, size, emission=0.0):
        mat = {"kind": "procedural", "color_a": rng.uniform(0.05, 0.9, 3).tolist(),
               "color_b": rng.uniform(0.05, 0.9, 3).tolist(), "scale": float(rng.uniform(2.0, 30.0)),
               "pattern": ["noise", "voronoi", "checker", "wave"][int(rng.integers(4))],
               "roughness": float(rng.uniform(0.3, 1.0))}
        if images and rng.random() < params.get("plane_image_prob", 0.5):
            mat = {"kind": "image", "path": str(images[int(rng.integers(len(images)))]),
                   "roughness": float(rng.uniform(0.3, 1.0))}
        if emission > 0:
            j = params.get("ceiling_color_jitter", 0.0)
            mat = {"kind": "emission", "strength": emission,
                   "color": np.clip(1.0 - rng.uniform(0, j, 3), 0, 1).tolist()}
        planes.append({"name": name, "T": _frame_T(origin, normal, x_hint).tolist(), "size_mm": list(size),
                       "material": mat})

    base = c1 * e1 + c2 * e2
    if cam_h > floor_h + 1.0:  # a camera below the floor would see only the floor's back
        plane("floor", base + floor_h * up, up, e1, (s1, s2))
    plane("ceiling", base + ceil_h * up, -up, e1, (s1, s2), emission=_u(rng, params["ceiling_strength"]))
    mid = (floor_h + ceil_h) / 2 * up
    plane("wall_n", c1 * e1 + hi2 * e2 + mid, -e2, e1, (s1, sh))
    plane("wall_s", c1 * e1 + lo2 * e2 + mid, e2, e1, (s1, sh))
    plane("wall_e", hi1 * e1 + c2 * e2 + mid, -e1, e2, (s2, sh))
    plane("wall_w", lo1 * e1 + c2 * e2 + mid, e1, e2, (s2, sh))

    if not params.get("closed", True):  # the floor alone (its draws kept): rays escape to the world's light
        planes = [p for p in planes if p["name"] == "floor"]
    # distractors on the floor around the target, not intersecting any target or each other
    spheres = [(c, r) for c, r in ctx.targets]
    distractors = []
    c0, r0 = ctx.targets[0]
    c0_floor = c0 - (c0 @ up - floor_h) * up
    for _ in range(_n(rng, params["distractors"])):
        for _try in range(20):
            size = _u(rng, params["distractor_size_mm"])
            ang = rng.uniform(0, 2 * np.pi)
            dist = r0 + size / 2 + _u(rng, params["distractor_ring_mm"])
            pos = c0_floor + dist * (np.cos(ang) * e1 + np.sin(ang) * e2) + (size / 2) * up
            if all(np.linalg.norm(pos - c) > r + size * 0.87 for c, r in spheres):
                break
        else:
            continue
        spheres.append((pos, size * 0.87))
        distractors.append(_primitive(rng, params["shapes"], pos, size, occluder=False))
    distractors += _occluders(rng, params, ctx, spheres)
    world = {"kind": "hdri", "path": _pick_hdri(rng, hdris), "strength": _u(rng, params["hdri_strength"]),
             "rotation_deg": float(rng.uniform(0, 360))} if hdris else {"kind": "uniform", "strength": 0.2}
    lights = []
    for _ in range(_n(rng, params["lights"]["count"])):
        p = (rng.uniform(lo1 + 0.2 * s1, hi1 - 0.2 * s1) * e1 + rng.uniform(lo2 + 0.2 * s2, hi2 - 0.2 * s2) * e2
             + (ceil_h - rng.uniform(0.05, 0.3) * sh) * up)
        lights.append({"type": "point", "location": p.tolist(), "power_w": _u(rng, params["lights"]["power_w"]),
                       "color": rng.uniform(0.85, 1.0, 3).tolist()})
    return {"background": {"kind": "world"}, "world": world, "room": planes, "distractors": distractors,
            "lights": lights}
