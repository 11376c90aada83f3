"""Blender adapter: one persistent Cycles scene, updated per frame from a
:class:`texpose.render.plan.FramePlan`, rendered to a multilayer EXR
(Combined, Z, Object Index, Normal) and read back as numpy passes.

Speed: the scene is built once (meshes from texpose arrays, materials, lights,
room planes, distractor primitives, world nodes) and only transforms, visibility
and material values change per frame; ``use_persistent_data`` keeps Cycles'
BVH and kernels between frames. Exactness: the pixel filter width is ~0, so
every sample of a pixel goes through its centre: the Z and Object Index passes
are point samples at the OpenCV pixel centres (anti-aliasing, when wanted,
comes from ``supersample``). Blender units are metres (mm / 1000).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import bpy
import mathutils
import numpy as np

from ...config import derive_seed
from ...data.io import read_exr
from ...geometry.conventions import T_CV2GL, blender_camera_from_K, invert_T
from ...geometry.mesh import Mesh
from ..labels import BACKGROUND_DEPTH, RenderPasses, srgb_to_linear
from ..plan import FramePlan
from ..recipes import MAX_PRIMITIVES
from ..spec import JobSpec

MM = 1e-3
MAX_LIGHTS = 6
ROOM_PLANES = ("floor", "ceiling", "wall_n", "wall_s", "wall_e", "wall_w")


def _mat(T_mm, scale: float = 1.0) -> mathutils.Matrix:
    T = np.array(T_mm, dtype=np.float64).copy()
    T[:3, 3] *= MM
    T[:3, :3] *= scale
    return mathutils.Matrix(T.tolist())


def mesh_from_arrays(name: str, V: np.ndarray, F: np.ndarray, normals: np.ndarray | None = None,
                     vertex_colors: np.ndarray | None = None, uv: np.ndarray | None = None) -> bpy.types.Mesh:
    """A Blender mesh with exactly these vertices (Blender units), faces, normals,
    colours (linear RGB, (V, 3)) and per-vertex UVs; no importer axis changes."""
    V = np.asarray(V, dtype=np.float32)
    F = np.asarray(F, dtype=np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(V))
    me.vertices.foreach_set("co", V.ravel())
    me.loops.add(F.size)
    me.loops.foreach_set("vertex_index", F.ravel())
    me.polygons.add(len(F))
    me.polygons.foreach_set("loop_start", np.arange(0, F.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    me.polygons.foreach_set("use_smooth", np.ones(len(F), dtype=bool))
    if normals is not None:
        me.normals_split_custom_set_from_vertices(np.asarray(normals, dtype=np.float32).tolist())
    if vertex_colors is not None:
        ca = me.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
        c = np.concatenate([vertex_colors, np.ones((len(V), 1))], 1).astype(np.float32)
        ca.data.foreach_set("color", c.ravel())
    if uv is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uv, dtype=np.float32)[F.ravel()].ravel())
    me.update()
    return me


def image_from_array(name: str, img: np.ndarray) -> bpy.types.Image:
    """A packed sRGB Blender image from (H, W, 3) uint8 whose row 0 is the top."""
    h, w = img.shape[:2]
    im = bpy.data.images.new(name, w, h, alpha=False)
    px = np.concatenate([img[::-1, :, :3].astype(np.float32) / 255.0, np.ones((h, w, 1), np.float32)], 2)
    im.pixels.foreach_set(px.ravel())
    im.pack()
    return im


def _primitive(shape: str):
    """Unit-size (1 m across) primitive as (V, F, vertex normals): the physics scenes' own meshes."""
    from ..physics import primitive_trimesh

    m = primitive_trimesh(shape)
    return np.asarray(m.vertices), np.asarray(m.faces), np.asarray(m.vertex_normals)


class BlenderScene:
    """The persistent scene of one worker process."""

    def __init__(self, job: JobSpec, meshes: dict[int, Mesh], max_instances: dict[int, int],
                 threads: int | None = None, tmp_dir: str | None = None):
        self.job = job
        s = job.render
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.sc = sc = bpy.context.scene
        self.tmp = Path(tempfile.mkdtemp(prefix="texpose_render_", dir=tmp_dir or _fast_tmp()))
        r = sc.render
        r.engine = "CYCLES"
        r.resolution_percentage = 100
        r.use_persistent_data = bool(s.persistent_data)
        r.threads_mode = "FIXED"
        r.threads = int(threads or s.threads or os.cpu_count() or 1)
        r.image_settings.media_type = "MULTI_LAYER_IMAGE"
        r.image_settings.file_format = "OPEN_EXR_MULTILAYER"
        r.image_settings.color_depth = "32"
        r.image_settings.exr_codec = "NONE"
        # interleaved EXR: the multi-part writer rejects non-square pixel aspects (fx != fy)
        r.image_settings.use_exr_interleave = True
        r.use_compositing = False
        r.use_sequencer = False
        cy = sc.cycles
        cy.samples = int(s.samples)
        cy.use_adaptive_sampling = s.adaptive_threshold > 0
        if s.adaptive_threshold > 0:
            cy.adaptive_threshold = float(s.adaptive_threshold)
            cy.adaptive_min_samples = int(s.adaptive_min_samples)
        cy.use_denoising = s.denoise == "cycles"  # Cycles' own OIDN: BlenderProc's way, for comparisons
        if s.denoise == "cycles":
            cy.denoiser = "OPENIMAGEDENOISE"
        cy.max_bounces = int(s.max_bounces)
        cy.diffuse_bounces = min(cy.diffuse_bounces, int(s.max_bounces))
        cy.glossy_bounces = min(cy.glossy_bounces, int(s.max_bounces))
        cy.transmission_bounces = min(cy.transmission_bounces, int(s.max_bounces))
        cy.caustics_reflective = cy.caustics_refractive = False
        cy.use_light_tree = bool(s.light_tree)  # off: ~40 % faster here with few lights and an HDRI
        cy.sample_clamp_indirect = float(s.clamp_indirect)  # fireflies from indirect light (0 = no clamp)
        cy.blur_glossy = float(s.filter_glossy)
        cy.pixel_filter_type = "GAUSSIAN"  # Cycles ignores the width of BOX (always 1 px)
        # all samples through the pixel centre: exact labels (a separate label render may blur colour)
        cy.filter_width = 0.01 if s.label_render == "same" else float(s.filter_width)
        cy.use_animated_seed = False
        self._device(s.device)
        sc.view_settings.view_transform = "Standard"
        vl = sc.view_layers[0]
        vl.name = "ViewLayer"
        vl.use_pass_z = True
        vl.use_pass_object_index = True
        vl.use_pass_normal = True
        vl.pass_alpha_threshold = 0.0  # index/depth from any surface hit, not only opaque enough ones
        vl.cycles.denoising_store_passes = s.denoise == "oidn"  # albedo and normal guides for our OIDN
        self.denoiser = None
        if s.denoise == "oidn":
            from .oidn import Denoiser

            self.denoiser = Denoiser(s.denoise_quality, threads=r.threads, device=s.device)

        cam = bpy.data.cameras.new("cam")
        cam.sensor_fit = "HORIZONTAL"
        cam.clip_start, cam.clip_end = 0.001, 1000.0
        self.cam = bpy.data.objects.new("cam", cam)
        sc.collection.objects.link(self.cam)
        sc.camera = self.cam

        self.meshes = meshes
        self.pool: dict[int, list[tuple[bpy.types.Object, dict]]] = {}
        for i, obj in enumerate(job.objects):
            self.pool[i] = [self._make_target(i, meshes[i], k) for k in range(max(1, max_instances.get(i, 1)))]
        self._make_world()
        self.lights = []
        for k in range(MAX_LIGHTS):
            ld = bpy.data.lights.new(f"point{k}", "POINT")
            ld.shadow_soft_size = 0.05
            ob = bpy.data.objects.new(f"point{k}", ld)
            sc.collection.objects.link(ob)
            ob.hide_render = True
            self.lights.append(ob)
        sun = bpy.data.lights.new("sun", "SUN")
        sun.angle = np.radians(3.0)
        self.sun = bpy.data.objects.new("sun", sun)
        sc.collection.objects.link(self.sun)
        self.sun.hide_render = True
        self.planes = {n: self._make_plane(n) for n in ROOM_PLANES} if self._needs_room() else {}
        self.distractors: list = []  # made on the first frame that has distractors or occluders
        self._physics_scene = None  # the physics scene of the last frame rendered (render())
        self._images: dict[str, bpy.types.Image] = {}

    # -------------------------------------------------------------- building
    def _needs_room(self) -> bool:
        """The recipe (or a custom recipe's base) builds a room: ``room``, ``physics``."""
        from ..spec import recipe_base

        return recipe_base(self.job) in ("room", "physics")

    def _device(self, device: str) -> None:
        if device == "cpu":
            self.sc.cycles.device = "CPU"
            return
        prefs = bpy.context.preferences.addons["cycles"].preferences
        prefs.compute_device_type = device.upper()
        prefs.get_devices()
        devs = [d for d in prefs.devices if d.type == device.upper()]
        if not devs:
            raise RuntimeError(f"render.device={device!r}: no {device.upper()} device found by Cycles "
                               f"(available: {sorted({d.type for d in prefs.devices})})")
        for d in prefs.devices:
            d.use = d.type == device.upper()
        self.sc.cycles.device = "GPU"

    def _make_target(self, i: int, m: Mesh, k: int):
        spec = self.job.objects[i].material
        key = f"mesh{i}"
        me = bpy.data.meshes.get(key)
        if me is None:
            vcol = srgb_to_linear(m.vertex_colors) if m.vertex_colors is not None else None
            use_tex = m.uv is not None and m.texture is not None and spec.kind in ("mesh", "texture")
            if spec.kind == "texture" and not use_tex:
                raise ValueError(f"{m.path}: material kind 'texture' but the model has no UV texture")
            if spec.kind == "vertex" and vcol is None:
                raise ValueError(f"{m.path}: material kind 'vertex' but the model has no vertex colours")
            me = mesh_from_arrays(key, m.vertices * MM, m.faces, m.vertex_normals, vcol,
                                  m.uv if use_tex else None)
        ob = bpy.data.objects.new(f"obj{i}_{k}", me)
        self.sc.collection.objects.link(ob)
        mat = bpy.data.materials.new(f"mat{i}_{k}")
        nt = mat.node_tree
        bsdf = nt.nodes["Principled BSDF"]
        hsv = nt.nodes.new("ShaderNodeHueSaturation")
        rgb = nt.nodes.new("ShaderNodeRGB")
        src = None
        if spec.kind in ("mesh", "texture") and m.uv is not None and m.texture is not None:
            tex = nt.nodes.new("ShaderNodeTexImage")
            tex.image = bpy.data.images.get(f"tex{i}") or image_from_array(f"tex{i}", m.texture)
            tex.interpolation = "Linear"
            src = tex.outputs["Color"]
        elif spec.kind in ("mesh", "vertex") and m.vertex_colors is not None:
            at = nt.nodes.new("ShaderNodeAttribute")
            at.attribute_name = "Col"
            src = at.outputs["Color"]
        else:
            rgb.outputs[0].default_value = (0.45, 0.45, 0.45, 1.0)
        nt.links.new((src or rgb.outputs[0]), hsv.inputs["Color"])
        nt.links.new(hsv.outputs["Color"], bsdf.inputs["Base Color"])
        # surface = mix(lit BSDF, the colour as unlit radiance) by the frame's emission share
        emis, mix = nt.nodes.new("ShaderNodeEmission"), nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(hsv.outputs["Color"], emis.inputs["Color"])
        nt.links.new(bsdf.outputs["BSDF"], mix.inputs[1])
        nt.links.new(emis.outputs["Emission"], mix.inputs[2])
        nt.links.new(mix.outputs["Shader"], nt.nodes["Material Output"].inputs["Surface"])
        mix.inputs["Fac"].default_value = 0.0
        me_mats = ob.data.materials
        if len(me_mats) == 0:
            me_mats.append(mat)
        # one material per instance: link it to the object, not the shared mesh
        ob.material_slots[0].link = "OBJECT"
        ob.material_slots[0].material = mat
        ob.hide_render = True
        return ob, {"bsdf": bsdf, "hsv": hsv, "rgb": rgb, "src": src, "nt": nt, "mix": mix}

    def _make_world(self) -> None:
        w = bpy.data.worlds.new("world")
        self.sc.world = w
        nt = w.node_tree
        self.w_bg = nt.nodes["Background"]
        self.w_env = nt.nodes.new("ShaderNodeTexEnvironment")
        self.w_map = nt.nodes.new("ShaderNodeMapping")
        tc = nt.nodes.new("ShaderNodeTexCoord")
        nt.links.new(tc.outputs["Generated"], self.w_map.inputs["Vector"])
        nt.links.new(self.w_map.outputs["Vector"], self.w_env.inputs["Vector"])
        self.w_nt = nt
        self._world_key = None
        # a small importance map: baking the default 1024 one costs seconds per change on a CPU
        w.cycles.sampling_method = "MANUAL"
        w.cycles.sample_map_resolution = 256

    def _make_plane(self, name: str):
        V = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]])
        F = np.array([[0, 1, 2], [0, 2, 3]])
        uv = V[:, :2] + 0.5
        me = mesh_from_arrays(f"plane_{name}", V, F, None, None, uv)
        ob = bpy.data.objects.new(f"plane_{name}", me)
        self.sc.collection.objects.link(ob)
        mat = bpy.data.materials.new(f"planemat_{name}")
        nt = mat.node_tree
        n = nt.nodes
        out, bsdf = n["Material Output"], n["Principled BSDF"]
        tc, mp = n.new("ShaderNodeTexCoord"), n.new("ShaderNodeMapping")
        nt.links.new(tc.outputs["UV"], mp.inputs["Vector"])
        pats = {"noise": n.new("ShaderNodeTexNoise"), "voronoi": n.new("ShaderNodeTexVoronoi"),
                "checker": n.new("ShaderNodeTexChecker"), "wave": n.new("ShaderNodeTexWave")}
        for p in pats.values():
            nt.links.new(mp.outputs["Vector"], p.inputs["Vector"])
        mix = n.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        img = n.new("ShaderNodeTexImage")
        nt.links.new(tc.outputs["UV"], img.inputs["Vector"])
        emis = n.new("ShaderNodeEmission")
        me.materials.append(mat)
        return ob, {"nt": nt, "out": out, "bsdf": bsdf, "map": mp, "pats": pats, "mix": mix, "img": img,
                    "emis": emis}

    def _make_distractors(self):
        out = []
        shapes = ("cube", "sphere", "cylinder", "cone", "torus")
        for shape in shapes:
            V, F, N = _primitive(shape)
            me = mesh_from_arrays(f"prim_{shape}", V, F, N)
            me.materials.append(bpy.data.materials.new(f"prim_{shape}_slot"))
        for k in range(MAX_PRIMITIVES):
            ob = bpy.data.objects.new(f"distractor{k}", bpy.data.meshes["prim_cube"])
            self.sc.collection.objects.link(ob)
            mat = bpy.data.materials.new(f"dmat{k}")
            ob.hide_render = True
            out.append((ob, mat))
        return out

    def _image(self, path: str, keep: int = 48) -> bpy.types.Image:
        """Load an image once; evict the least recently used unused ones (long jobs over
        big photo folders would otherwise grow without bound)."""
        if path in self._images:
            self._images[path] = self._images.pop(path)  # most recent last
            return self._images[path]
        while len(self._images) >= keep:
            old = next(iter(self._images))
            im = self._images.pop(old)
            if im.users == 0:
                bpy.data.images.remove(im)
            else:
                self._images[old] = im  # still in use: keep, try the next one
                if all(i.users > 0 for i in self._images.values()):
                    break
        self._images[path] = bpy.data.images.load(path, check_existing=True)
        return self._images[path]

    # -------------------------------------------------------------- per frame
    def apply(self, plan: FramePlan) -> None:
        s = self.job.render.supersample
        K = np.asarray(plan.cam_K, dtype=np.float64).copy()
        # supersampled pixel (s u + (s - 1) / 2) has the output pixel u's centre
        K[:2, :2] *= s
        K[:2, 2] = K[:2, 2] * s + (s - 1) / 2.0
        W, H = plan.width * s, plan.height * s
        bc = blender_camera_from_K(K, W, H)
        cam = self.cam.data
        cam.lens, cam.sensor_width = bc.lens_mm, bc.sensor_width_mm
        cam.shift_x, cam.shift_y = bc.shift_x, bc.shift_y
        r = self.sc.render
        r.resolution_x, r.resolution_y = W, H
        r.pixel_aspect_x, r.pixel_aspect_y = bc.pixel_aspect_x, bc.pixel_aspect_y
        self.cam.matrix_world = _mat(invert_T(plan.T_w2c) @ T_CV2GL)
        # a sampling seed per frame (from the job seed and the frame index, so sharding cannot
        # change it): noise is not the same pattern in every image
        self.sc.cycles.seed = derive_seed(self.job.seed, "cycles", plan.frame)
        # targets: set only what changed (every write tags the datablock and costs a Cycles re-sync)
        used = {i: 0 for i in self.pool}
        shown = set()
        for k, ip in enumerate(plan.instances):
            j = used[ip.obj_index]
            if j >= len(self.pool[ip.obj_index]):
                raise RuntimeError(f"frame {plan.frame}: more instances of object {ip.obj_id} than pooled")
            used[ip.obj_index] += 1
            ob, n = self.pool[ip.obj_index][j]
            shown.add(ob.name)
            _prop(ob, "hide_render", False)
            _prop(ob, "pass_index", k + 1)
            _matrix(ob, _mat(ip.T_m2w))
            _set(n["bsdf"].inputs["Roughness"], ip.roughness)
            _set(n["bsdf"].inputs["Metallic"], ip.metallic)
            _set(n["bsdf"].inputs["Specular IOR Level"], ip.specular)
            _set(n["hsv"].inputs["Value"], ip.value_scale)
            _set(n["mix"].inputs["Fac"], ip.emission)
            if ip.base_color is not None:
                _set(n["rgb"].outputs[0], (*srgb_to_linear(np.array(ip.base_color)).tolist(), 1.0))
                if not n["hsv"].inputs["Color"].links or n["hsv"].inputs["Color"].links[0].from_node != n["rgb"]:
                    n["nt"].links.new(n["rgb"].outputs[0], n["hsv"].inputs["Color"])
        for ob, _ in (x for v in self.pool.values() for x in v):
            if ob.name not in shown:
                _prop(ob, "hide_render", True)
        self._apply_scene(plan.scene)

    def _apply_scene(self, scene: dict) -> None:
        bg = scene.get("background", {"kind": "world"})
        self.sc.render.film_transparent = bg["kind"] != "world"
        world = scene.get("world", {"kind": "uniform", "strength": 1.0})
        nt = self.w_nt
        # touch the world only where it changed: any change re-bakes its importance map
        key = (world["kind"], world.get("path"))
        if key != self._world_key:
            for l in list(self.w_bg.inputs["Color"].links):
                nt.links.remove(l)
            if world["kind"] == "hdri":
                self.w_env.image = self._image(world["path"])
                nt.links.new(self.w_env.outputs["Color"], self.w_bg.inputs["Color"])
            self._world_key = key
        if world["kind"] == "hdri":
            _set(self.w_map.inputs["Rotation"], (0.0, 0.0, float(np.radians(world.get("rotation_deg", 0.0)))))
        else:
            _set(self.w_bg.inputs["Color"], (*world.get("color", (1.0, 1.0, 1.0)), 1.0))
        _set(self.w_bg.inputs["Strength"], float(world.get("strength", 1.0)))
        # lights
        pts = [l for l in scene.get("lights", []) if l["type"] == "point"]
        for k, ob in enumerate(self.lights):
            _prop(ob, "hide_render", k >= len(pts))
            if k < len(pts):
                ob.location = [x * MM for x in pts[k]["location"]]
                ob.data.energy = float(pts[k]["power_w"])
                ob.data.color = pts[k].get("color", (1, 1, 1))
        suns = [l for l in scene.get("lights", []) if l["type"] == "sun"]
        _prop(self.sun, "hide_render", not suns)
        if suns:
            d = mathutils.Vector(suns[0]["direction"]).normalized()
            self.sun.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()
            self.sun.data.energy = float(suns[0]["strength"])
        # room
        planes = {p["name"]: p for p in scene.get("room", [])}
        for name, (ob, n) in self.planes.items():
            p = planes.get(name)
            _prop(ob, "hide_render", p is None)
            if p is None:
                continue
            T = np.array(p["T"], dtype=np.float64)
            S = np.diag([p["size_mm"][0] * MM, p["size_mm"][1] * MM, 1.0, 1.0])
            T[:3, 3] *= MM
            ob.matrix_world = mathutils.Matrix((T @ S).tolist())
            self._plane_material(n, p["material"])
        # distractors / occluders
        ds = scene.get("distractors", [])
        if ds and not self.distractors:
            self.distractors = self._make_distractors()
        for k, (ob, mat) in enumerate(self.distractors):
            _prop(ob, "hide_render", k >= len(ds))
            if k >= len(ds):
                continue
            d = ds[k]
            me = bpy.data.meshes[f"prim_{d['shape']}"]
            if ob.data != me:
                ob.data = me
            ob.matrix_world = _mat(d["T"], scale=d["size_mm"] * MM)
            self._pbr(mat, d)
            if ob.material_slots[0].link != "OBJECT":
                ob.material_slots[0].link = "OBJECT"
            if ob.material_slots[0].material != mat:
                ob.material_slots[0].material = mat

    def _pbr(self, mat, d: dict) -> None:
        b = mat.node_tree.nodes["Principled BSDF"]
        b.inputs["Base Color"].default_value = (*srgb_to_linear(np.array(d["color"])).tolist(), 1.0)
        b.inputs["Roughness"].default_value = d["roughness"]
        b.inputs["Metallic"].default_value = d["metallic"]

    def _plane_material(self, n: dict, m: dict) -> None:
        nt, links = n["nt"], n["nt"].links
        key = (m["kind"], m.get("pattern"), m.get("path"))
        if n.get("key") == key:  # same shader graph: only values change (no relinking, no recompile)
            self._plane_values(n, m)
            return
        n["key"] = key
        for sock in (n["out"].inputs["Surface"], n["bsdf"].inputs["Base Color"], n["mix"].inputs["Factor"]):
            for l in list(sock.links):
                links.remove(l)
        if m["kind"] == "emission":
            links.new(n["emis"].outputs["Emission"], n["out"].inputs["Surface"])
        else:
            links.new(n["bsdf"].outputs["BSDF"], n["out"].inputs["Surface"])
        if m["kind"] == "image":
            n["img"].image = self._image(m["path"])
            links.new(n["img"].outputs["Color"], n["bsdf"].inputs["Base Color"])
        elif m["kind"] == "procedural":
            pat = n["pats"][m["pattern"]]
            fac = pat.outputs["Fac"] if "Fac" in pat.outputs else pat.outputs["Distance"]
            links.new(fac, n["mix"].inputs["Factor"])
            links.new(n["mix"].outputs["Result"], n["bsdf"].inputs["Base Color"])
        self._plane_values(n, m)

    def _plane_values(self, n: dict, m: dict) -> None:
        if m["kind"] == "emission":
            _set(n["emis"].inputs["Color"], (*m["color"], 1.0))
            _set(n["emis"].inputs["Strength"], float(m["strength"]))
            return
        _set(n["bsdf"].inputs["Roughness"], float(m.get("roughness", 0.7)))
        if m["kind"] == "procedural":
            _set(n["map"].inputs["Scale"], (float(m["scale"]),) * 3)
            _set(n["mix"].inputs["A"], (*srgb_to_linear(np.array(m["color_a"])).tolist(), 1.0))
            _set(n["mix"].inputs["B"], (*srgb_to_linear(np.array(m["color_b"])).tolist(), 1.0))

    def render(self, plan: FramePlan) -> tuple[RenderPasses, float]:
        """Apply the plan, render, read the passes. Returns (passes, seconds)."""
        ph = plan.scene.get("physics")
        if ph is not None and self.job.render.persistent_data:
            # a new physics scene moves every body at once, and Cycles' persistent data then refits its BVH: the
            # frame's noise would depend on the scenes this worker rendered before (another shard's differs). A
            # scene's first view is built afresh; its other views only move the camera and reuse it
            new = ph["scene"] != self._physics_scene
            self.sc.render.use_persistent_data = not new
            self._physics_scene = ph["scene"]
        self.apply(plan)
        path = self.tmp / f"frame_{plan.im_id:06d}.exr"
        self.sc.render.filepath = str(path)
        t0 = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        dt = time.perf_counter() - t0
        ch = read_exr(path)
        path.unlink(missing_ok=True)
        passes = passes_from_channels(ch)
        if self.denoiser is not None:  # the beauty pass only: the labels stay point samples
            t1 = time.perf_counter()
            g = lambda name: np.stack([_channel(ch, f".{name}.{c}") for c in name_axes(name)], -1)  # noqa: E731
            # with point-sampled colour, pixels that hit nothing show the world (or the transparent film)
            # exactly: kept out of the filter (a 1.5 px filter mixes them with surfaces: all filtered)
            s, d = self.job.render, passes.depth_mm
            keep = s.denoise_world == "keep" or (s.denoise_world == "auto" and self.sc.render.film_transparent)
            exact = ~(np.isfinite(d) & (d < BACKGROUND_DEPTH)) if keep and s.label_render == "same" else None
            passes.rgba[..., :3] = self.denoiser.denoise(passes.rgba[..., :3], g("Denoising Albedo"),
                                                         g("Denoising Normal"), exact)
            dt += time.perf_counter() - t1
        return passes, dt

    def render_labels(self, plan: FramePlan) -> tuple[RenderPasses, float]:
        """A second, label-only render (1 sample, point-sampled pixels) of the
        applied frame: what BlenderProc-style pipelines do; kept for comparisons."""
        cy = self.sc.cycles
        keep = (cy.samples, cy.use_denoising, cy.use_adaptive_sampling, cy.filter_width)
        cy.samples, cy.use_denoising, cy.use_adaptive_sampling, cy.filter_width = 1, False, False, 0.01
        path = self.tmp / f"labels_{plan.im_id:06d}.exr"
        self.sc.render.filepath = str(path)
        t0 = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        dt = time.perf_counter() - t0
        cy.samples, cy.use_denoising, cy.use_adaptive_sampling, cy.filter_width = keep
        ch = read_exr(path)
        path.unlink(missing_ok=True)
        return passes_from_channels(ch), dt

    def close(self) -> None:
        if self.denoiser is not None:
            self.denoiser.close()
        for p in self.tmp.glob("*"):
            p.unlink(missing_ok=True)
        self.tmp.rmdir()


def _prop(ob, name: str, value) -> None:
    if getattr(ob, name) != value:
        setattr(ob, name, value)


def _matrix(ob, M: mathutils.Matrix, tol: float = 1e-9) -> None:
    cur = ob.matrix_world
    if any(abs(cur[i][j] - M[i][j]) > tol for i in range(4) for j in range(4)):
        ob.matrix_world = M


def _set(socket, value) -> None:
    """Set a socket's default value only when it differs (each set tags the datablock changed)."""
    cur = socket.default_value
    try:
        same = np.allclose(np.asarray(cur, dtype=np.float64), np.asarray(value, dtype=np.float64), atol=1e-7)
    except (TypeError, ValueError):
        same = False
    if not same:
        socket.default_value = value


def _channel(ch: dict[str, np.ndarray], name: str) -> np.ndarray:
    for k, v in ch.items():
        if k.endswith(name):
            return v
    raise KeyError(f"render result lacks channel *{name} (have {sorted(ch)})")


def name_axes(name: str) -> str:
    return "XYZ" if name.endswith("Normal") else "RGB"


def passes_from_channels(ch: dict[str, np.ndarray]) -> RenderPasses:
    """Named channels of Blender's multilayer EXR -> :class:`RenderPasses` (mm)."""

    def get(name):
        return _channel(ch, name)

    rgba = np.stack([get(".Combined." + c) for c in "RGBA"], -1)
    index = np.rint(get(".IndexOB.X") if any(k.endswith(".IndexOB.X") for k in ch)
                    else get(".Object Index.X")).astype(np.int64)
    depth = get(".Depth.Z").astype(np.float64) / MM
    normal = np.stack([get(".Normal." + c) for c in "XYZ"], -1)
    return RenderPasses(rgba=rgba, index=index, depth_mm=depth, normal_w=normal)


def _fast_tmp() -> str | None:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
