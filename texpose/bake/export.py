"""Textured-mesh export: OBJ + MTL + PNG, GLB (PBR), BOP PLY (``comment
TextureFile`` + texture_u/v), vertex-coloured PLY, models_info.json entry.

Coordinates are the model frame in mm in every format (OBJ, PLY: BOP's convention). The GLB follows
glTF's: metres and +Y up, by a node matrix (``T_GLTF_FROM_BOP``, texpose.geometry.conventions) over the
unchanged mm vertices, recorded with the source frame and unit in the asset's ``extras.texpose``;
:func:`texpose.geometry.mesh.load_mesh` undoes exactly that node, so a GLB of ours reads back in BOP mm.
``frame="bop"`` writes the identity node instead (mm, BOP axes) for pipelines that want them. UVs follow
the OBJ/Blender/BOP convention (v = 0 at the bottom row of the PNG); glTF's flipped v is handled by
trimesh's exporter. Every write is atomic.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.bop import ModelInfo, model_info_record, read_models_info
from ..data.io import write_bytes, write_image, write_json, write_text
from ..geometry.conventions import T_GLTF_FROM_BOP
from ..geometry.mesh import Mesh, model_diameter, sample_texture


@dataclass
class TexturedMesh:
    """A mesh with one texture: vertices (V, 3) mm, faces (F, 3), normals (V, 3),
    uv (V, 2) (v = 0 at the bottom), texture (H, W, 3) uint8 (row 0 = v = 1)."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    texture: np.ndarray

    def to_mesh(self) -> Mesh:
        return Mesh(self.vertices, self.faces, self.normals, None, self.uv, self.texture)

    def vertex_colors(self) -> np.ndarray:
        """(V, 3) float32 colours read from the texture at each vertex's uv."""
        return sample_texture(self.texture, self.uv)


def _fmt(rows: np.ndarray, prefix: str, fmt: str) -> str:
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt=f"{prefix} " + " ".join([fmt] * rows.shape[1]))
    return buf.getvalue()


def export_texture(tm: TexturedMesh, path: str | Path) -> Path:
    """The texture as an RGB PNG."""
    write_image(path, np.ascontiguousarray(tm.texture[..., :3], dtype=np.uint8))
    return Path(path)


def export_obj(tm: TexturedMesh, path: str | Path, texture_name: str | None = None,
               material_name: str = "baked") -> list[Path]:
    """OBJ (v, vt, vn, f v/vt/vn) + MTL next to it + the PNG (``texture_name``,
    default: the OBJ's stem + .png). Returns the written paths."""
    path = Path(path)
    tex_name = texture_name or path.with_suffix(".png").name
    mtl = path.with_suffix(".mtl")
    f1 = np.asarray(tm.faces, np.int64) + 1
    head = f"# texpose baked texture; units: mm\nmtllib {mtl.name}\no {path.stem}\n"
    # one index space for v, vt and vn: "f a/a/a b/b/b c/c/c"
    text = (head + _fmt(np.asarray(tm.vertices), "v", "%.6f") + _fmt(np.asarray(tm.uv), "vt", "%.7f")
            + _fmt(np.asarray(tm.normals), "vn", "%.6f") + f"usemtl {material_name}\ns 1\n"
            + _face_text(f1))
    write_text(path, text)
    # Pr/Pm: PBR roughness/metallic extension read by Blender's importer
    write_text(mtl, f"# texpose\nnewmtl {material_name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nNs 0\n"
                    f"d 1\nillum 1\nPr 1\nPm 0\nmap_Kd {tex_name}\n")
    png = export_texture(tm, path.parent / tex_name)
    return [path, mtl, png]


def _face_text(f1: np.ndarray) -> str:
    buf = io.StringIO()
    np.savetxt(buf, np.repeat(f1, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    return buf.getvalue()


GLB_FRAMES = ("gltf", "bop")


def export_glb(tm: TexturedMesh, path: str | Path, frame: str = "gltf", extras: dict | None = None) -> Path:
    """Binary glTF with a PBR material (baseColorTexture, roughness 1, metallic 0). ``frame`` "gltf":
    metres, +Y up (the node matrix ``T_GLTF_FROM_BOP``); "bop": mm in the BOP model frame. ``extras``
    join the asset's ``extras.texpose`` record (e.g. the obj_id)."""
    import trimesh
    from trimesh.exchange.gltf import export_glb as _export

    from PIL import Image

    if frame not in GLB_FRAMES:
        raise ValueError(f"glb frame {frame!r} not in {GLB_FRAMES}")
    node = T_GLTF_FROM_BOP if frame == "gltf" else np.eye(4)
    mat = trimesh.visual.material.PBRMaterial(name="baked", baseColorTexture=Image.fromarray(tm.texture[..., :3]),
                                              metallicFactor=0.0, roughnessFactor=1.0, doubleSided=False)
    mesh = trimesh.Trimesh(np.asarray(tm.vertices), tm.faces, vertex_normals=tm.normals,
                           visual=trimesh.visual.TextureVisuals(uv=tm.uv, material=mat), process=False)
    scene = trimesh.Scene()
    scene.add_geometry(mesh, node_name="model", geom_name="model", transform=node)
    record = {"frame": frame, "source": "BOP model frame", "source_unit": "mm",
              "node_from_source": node.tolist(), **(extras or {})}

    def post(tree: dict) -> None:
        tree.setdefault("asset", {}).setdefault("extras", {})["texpose"] = record

    write_bytes(path, _export(scene, include_normals=True, tree_postprocessor=post))
    return Path(path)


def _ply_bytes(vertex: np.ndarray, faces: np.ndarray, comments: list[str]) -> bytes:
    types = {np.dtype("<f4"): "float", np.dtype("u1"): "uchar", np.dtype("<f8"): "double"}
    head = ["ply", "format binary_little_endian 1.0"] + [f"comment {c}" for c in comments]
    head.append(f"element vertex {len(vertex)}")
    head += [f"property {types[vertex.dtype[n]]} {n}" for n in vertex.dtype.names]
    head += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    fr = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fr["n"], fr["i"] = 3, faces
    return ("\n".join(head) + "\n").encode() + vertex.tobytes() + fr.tobytes()


def export_bop_ply(tm: TexturedMesh, path: str | Path, texture_name: str | None = None) -> Path:
    """BOP textured model: mm, ``comment TextureFile NAME`` and per-vertex
    texture_u/texture_v (seam vertices duplicated), normals. Does not write the PNG."""
    path = Path(path)
    tex_name = texture_name or path.with_suffix(".png").name
    dt = [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz", "texture_u", "texture_v")]
    v = np.zeros(len(tm.vertices), dtype=dt)
    for k, n in enumerate("xyz"):
        v[n] = tm.vertices[:, k]
        v["n" + n] = tm.normals[:, k]
    v["texture_u"], v["texture_v"] = tm.uv[:, 0], tm.uv[:, 1]
    write_bytes(path, _ply_bytes(v, np.asarray(tm.faces), [f"TextureFile {tex_name}", "units mm (texpose bake)"]))
    return path


def export_vertex_color_ply(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, colors: np.ndarray,
                            path: str | Path) -> Path:
    """Vertex-coloured PLY (mm, normals, uchar red/green/blue) for tools without UVs.
    colors (V, 3) float in [0, 1]."""
    dt = [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz")] + [(n, "u1") for n in ("red", "green", "blue")]
    v = np.zeros(len(vertices), dtype=dt)
    c8 = np.clip(np.rint(np.asarray(colors) * 255.0), 0, 255).astype(np.uint8)
    for k, n in enumerate("xyz"):
        v[n] = vertices[:, k]
        v["n" + n] = normals[:, k]
    for k, n in enumerate(("red", "green", "blue")):
        v[n] = c8[:, k]
    write_bytes(path, _ply_bytes(v, np.asarray(faces), ["units mm (texpose bake)"]))
    return Path(path)


def model_info_for(obj_id: int, vertices: np.ndarray) -> ModelInfo:
    """models_info.json entry (diameter, min, size in mm) of a model; no symmetries."""
    v = np.asarray(vertices, np.float64)
    return ModelInfo(obj_id, model_diameter(v), v.min(0), v.max(0) - v.min(0))


def write_model_info(path: str | Path, info: ModelInfo) -> Path:
    """Add or replace ``info``'s entry in models_info.json (created if missing);
    the other entries are kept."""
    path = Path(path)
    infos = read_models_info(path) if path.is_file() else {}
    infos[info.obj_id] = info
    write_json(path, {str(k): model_info_record(infos[k]) for k in sorted(infos)})
    return path
