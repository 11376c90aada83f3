"""Import a baked OBJ or GLB with bpy and dump what Blender sees (run as a child
process so bpy's global state stays out of pytest).

Usage: python -m texpose.render.blender.import_check obj|glb|usd FILE OUT.npz
OUT holds loop_xyz (L, 3) world coordinates of each face corner, loop_uv (L, 2),
image (H, W, 4) float pixels as Blender stores them (row 0 at the bottom),
image_name, and the material's roughness / metallic.
"""
import sys

import numpy as np


def main(kind: str, path: str, out: str) -> None:
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if kind == "obj":
        bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    elif kind == "usd":  # .usda / .usdz; the importer applies the stage's metersPerUnit and upAxis
        bpy.ops.wm.usd_import(filepath=path)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    assert len(meshes) == 1, f"expected one mesh object, got {[o.name for o in meshes]}"
    ob = meshes[0]
    me = ob.data
    bpy.context.view_layer.update()  # world matrices of imported hierarchies (USD: Xform over Mesh)
    M = np.array(ob.matrix_world)
    co = np.zeros(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    lv = np.zeros(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", lv)
    uv = np.zeros(len(me.loops) * 2)
    me.uv_layers.active.data.foreach_get("uv", uv)
    mat = me.materials[0]
    tex = [n for n in mat.node_tree.nodes if n.type == "TEX_IMAGE"]
    assert tex and tex[0].image is not None, "no Image Texture node with an image"
    img = tex[0].image
    w, h = img.size
    px = np.zeros(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bsdf = [n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"][0]
    linked = any(l.from_node == tex[0] for l in bsdf.inputs["Base Color"].links)
    np.savez(out, loop_xyz=co[lv], loop_uv=uv.reshape(-1, 2), image=px.reshape(h, w, 4),
             image_name=str(img.filepath or img.name), linked=linked,
             roughness=float(bsdf.inputs["Roughness"].default_value),
             metallic=float(bsdf.inputs["Metallic"].default_value))


if __name__ == "__main__":
    main(*sys.argv[1:4])
