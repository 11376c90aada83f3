"""Render a baked OBJ, GLB or USD with Blender (Cycles, CPU, 1 thread) at an OpenCV pose, its
texture as pure emission (no lighting), so the image holds the texture colour seen
through each pixel centre. Runs as a child process (bpy state stays out of pytest).

Usage: python -m texpose.render.blender.emission_render FILE.{obj,glb,usda,usdz} POSE.npz OUT.png
A GLB or USD imports in metres (glTF's unit; the USD stage's metersPerUnit): its root objects are scaled
by 1000 back to the mm of the pose, so a wrong unit or axis of an export shows as a wrong silhouette.
POSE holds T_m2c (4, 4) mm, cam_K (3, 3), height, width.
"""
import sys

import numpy as np


def main(obj: str, pose: str, out: str) -> None:
    import bpy
    import mathutils

    from texpose.geometry.conventions import T_cam_cv_to_blender_world, blender_camera_from_K

    d = np.load(pose)
    H, W = int(d["height"]), int(d["width"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    suffix = obj.rsplit(".", 1)[-1].lower()
    if suffix == "obj":
        bpy.ops.wm.obj_import(filepath=obj, forward_axis="Y", up_axis="Z")
    else:
        if suffix == "glb":
            bpy.ops.import_scene.gltf(filepath=obj)
        else:
            bpy.ops.wm.usd_import(filepath=obj)
        for root in [o for o in bpy.context.scene.objects if o.parent is None]:
            root.matrix_world = mathutils.Matrix.Scale(1000.0, 4) @ root.matrix_world
        bpy.context.view_layer.update()
    ob = [o for o in bpy.context.scene.objects if o.type == "MESH"][0]
    mat = ob.data.materials[0]
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = [n for n in nodes if n.type == "TEX_IMAGE"][0]
    tex.interpolation = "Linear"
    emit = nodes.new("ShaderNodeEmission")
    outn = [n for n in nodes if n.type == "OUTPUT_MATERIAL"][0]
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    links.new(emit.outputs["Emission"], outn.inputs["Surface"])
    scene = bpy.context.scene
    cam_data = bpy.data.cameras.new("cam")
    bc = blender_camera_from_K(d["cam_K"], W, H)
    cam_data.lens, cam_data.sensor_width, cam_data.sensor_fit = bc.lens_mm, bc.sensor_width_mm, bc.sensor_fit
    cam_data.shift_x, cam_data.shift_y = bc.shift_x, bc.shift_y
    cam_data.clip_start, cam_data.clip_end = 1.0, 100000.0  # scene units are mm
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    cam.matrix_world = mathutils.Matrix(T_cam_cv_to_blender_world(d["T_m2c"]).tolist())  # rows
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    r.pixel_aspect_x, r.pixel_aspect_y = bc.pixel_aspect_x, bc.pixel_aspect_y
    r.engine = "CYCLES"
    r.threads_mode, r.threads = "FIXED", 1
    r.film_transparent = True
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    scene.cycles.use_denoising = False
    scene.cycles.filter_width = 0.01  # one ray through each pixel centre, like the ray caster
    scene.cycles.max_bounces = 0
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGBA"
    r.image_settings.color_depth = "8"
    r.filepath = out
    bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    main(*sys.argv[1:4])
