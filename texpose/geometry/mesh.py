"""Object models: loading (BOP PLY ascii/binary with vertex colours or
``comment TextureFile`` + texture_u/v, OBJ, GLB), sizes, NOCS, normals, colour lookup.

Models are kept in millimetres (BOP). A model whose size looks like metres is
rejected unless the caller says ``units="m"``, in which case it is scaled to mm.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh


class MeshError(ValueError):
    """A model file is missing, unreadable or not what texpose expects."""


@dataclass
class Mesh:
    """A triangle mesh in millimetres with optional appearance.

    vertices (V, 3) float64 mm; faces (F, 3) int64; vertex_normals (V, 3);
    vertex_colors (V, 3) float32 in [0, 1] or None; uv (V, 2) or None
    with texture (Ht, Wt, 3) uint8 (row 0 is v = 1, the OBJ/Blender/BOP convention).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    path: Path | None = None
    _tm: trimesh.Trimesh | None = field(default=None, repr=False)

    # ------------------------------------------------------------ derived
    @property
    def trimesh(self) -> trimesh.Trimesh:
        """trimesh view (process=False keeps vertex order and seams)."""
        if self._tm is None:
            self._tm = trimesh.Trimesh(self.vertices, self.faces, process=False)
        return self._tm

    @property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit face normals (right-handed winding)."""
        return np.asarray(self.trimesh.face_normals)

    @property
    def bbox_min(self) -> np.ndarray:
        return self.vertices.min(0)

    @property
    def bbox_max(self) -> np.ndarray:
        return self.vertices.max(0)

    @property
    def extent(self) -> np.ndarray:
        return self.bbox_max - self.bbox_min

    @property
    def diameter(self) -> float:
        """Largest distance between two vertices (as BOP's models_info), mm."""
        return model_diameter(self.vertices)

    def bbox_corners(self) -> np.ndarray:
        """(8, 3) corners of the axis-aligned model box."""
        lo, hi = self.bbox_min, self.bbox_max
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def nocs(self, points_m: np.ndarray) -> np.ndarray:
        """Normalised object coordinates in [0, 1]^3 (NOCS, Wang et al. 2019):
        centre of the box at 0.5, scaled by the box diagonal."""
        return nocs_from_points(points_m, self.bbox_min, self.bbox_max)

    def colors_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Surface colour (N, 3) float in [0, 1] at faces (N,) and barycentrics (N, 3)."""
        if self.uv is not None and self.texture is not None:
            uv = np.einsum("nk,nkc->nc", bary, self.uv[self.faces[face]])
            return sample_texture(self.texture, uv)
        if self.vertex_colors is not None:
            return np.einsum("nk,nkc->nc", bary, self.vertex_colors[self.faces[face]]).astype(np.float32)
        return np.full((len(face), 3), 0.7, dtype=np.float32)

    def normals_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Interpolated unit vertex normals (N, 3) in the model frame."""
        n = np.einsum("nk,nkc->nc", bary, self.vertex_normals[self.faces[face]])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def transformed(self, T: np.ndarray) -> "Mesh":
        """A copy with vertices and normals moved by the rigid T (4, 4)."""
        R, t = T[:3, :3], T[:3, 3]
        return Mesh(self.vertices @ R.T + t, self.faces, self.vertex_normals @ R.T,
                    self.vertex_colors, self.uv, self.texture, self.path)


def model_diameter(vertices: np.ndarray) -> float:
    """Exact max pairwise distance, computed on the convex hull's vertices."""
    v = np.asarray(vertices, dtype=np.float64)
    try:
        hull = trimesh.convex.convex_hull(v)
        v = np.asarray(hull.vertices)
    except Exception:  # degenerate (flat) input: fall back to all points
        pass
    best = 0.0
    for i in range(0, len(v), 2048):
        d = np.linalg.norm(v[i:i + 2048, None, :] - v[None, :, :], axis=-1)
        best = max(best, float(d.max()))
    return best


def nocs_from_points(points_m: np.ndarray, bbox_min: np.ndarray, bbox_max: np.ndarray) -> np.ndarray:
    """(N, 3) model points -> NOCS in [0, 1]^3 (box centred, divided by the diagonal)."""
    c = (np.asarray(bbox_min) + np.asarray(bbox_max)) / 2.0
    diag = float(np.linalg.norm(np.asarray(bbox_max) - np.asarray(bbox_min)))
    return (np.asarray(points_m) - c) / diag + 0.5


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup. uv (N, 2) in [0, 1], v = 0 at the *bottom* row.

    Returns (N, 3) float32 in [0, 1]. Texel (i, j) centre sits at
    u = (j + 0.5) / W, v = 1 - (i + 0.5) / H.
    """
    tex = np.asarray(texture, dtype=np.float32)[..., :3] / 255.0
    Ht, Wt = tex.shape[:2]
    x = np.clip(uv[:, 0] * Wt - 0.5, 0, Wt - 1)
    y = np.clip((1.0 - uv[:, 1]) * Ht - 0.5, 0, Ht - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, Wt - 1), np.minimum(y0 + 1, Ht - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx) * (1 - fy)
            + (tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx) * fy).astype(np.float32)


def _texture_comment(path: Path) -> str | None:
    """Name in a BOP PLY's ``comment TextureFile NAME`` header line, if any."""
    with open(path, "rb") as f:
        for _ in range(64):
            line = f.readline()
            if not line or line.startswith(b"end_header"):
                break
            if line.lower().startswith(b"comment texturefile"):
                return line.split(None, 2)[2].decode().strip()
    return None


def load_mesh(path: str | Path, units: str = "mm", max_extent_m_guess: float = 5.0) -> Mesh:
    """Load a model (PLY, OBJ, GLB/GLTF, OFF, STL) into a :class:`Mesh` in mm.

    ``units`` is the unit of the file ('mm' for BOP, or 'm'); a file said to be in
    mm whose largest extent is below ``max_extent_m_guess`` is taken to be in metres
    by mistake and raises :class:`MeshError`.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: model file not found")
    try:
        loaded = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from e
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path}: no triangles in the file")
    tm = loaded
    rec = gltf_texpose_record(path)
    glb_normals = None
    if rec is not None:  # our GLB: its vertices are BOP mm under a node (glTF's metres, +Y up): undo the node
        tm, glb_normals = _texpose_glb_geometry(path, rec)
    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    if not np.isfinite(V).all():
        raise MeshError(f"{path}: vertices contain NaN or inf")
    scale = {"mm": 1.0, "m": 1000.0, "cm": 10.0, "dm": 100.0}.get(units)
    if scale is None:
        raise MeshError(f"{path}: unknown units {units!r} (mm, cm, dm or m)")
    ext = float((V.max(0) - V.min(0)).max())
    if units == "mm" and ext < max_extent_m_guess:
        raise MeshError(f"{path}: model is {ext:.4g} units across; BOP models are in mm, this "
                        f"looks like metres. Convert it, or pass units='m'.")
    V = V * scale
    vcol = uv = tex = None
    vis = tm.visual
    if vis.kind == "vertex":
        vcol = np.asarray(vis.vertex_colors, dtype=np.float32)[:, :3] / 255.0
    elif vis.kind == "texture" and getattr(vis, "uv", None) is not None:
        uv = np.asarray(vis.uv, dtype=np.float64)[:, :2]
        mat = vis.material
        img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        if img is None and path.suffix.lower() == ".ply":
            name = _texture_comment(path)
            if name and (path.parent / name).is_file():
                from PIL import Image
                img = Image.open(path.parent / name)
        if img is not None:
            tex = np.asarray(img.convert("RGB"))
        else:
            uv = None
    elif vis.kind == "face":
        # expand per-face colours to vertices (averaging shared ones)
        fc = np.asarray(vis.face_colors, dtype=np.float32)[:, :3] / 255.0
        vcol = np.zeros((len(V), 3), np.float32)
        cnt = np.zeros(len(V), np.float32)
        np.add.at(vcol, F.reshape(-1), np.repeat(fc, 3, axis=0))
        np.add.at(cnt, F.reshape(-1), 1)
        vcol /= np.maximum(cnt, 1)[:, None]
    tmp = trimesh.Trimesh(V, F, process=False)
    normals = np.asarray(tmp.vertex_normals, dtype=np.float64)
    file_normals = _file_vertex_normals(tm) if glb_normals is None else glb_normals
    if file_normals is not None:
        n = np.linalg.norm(file_normals, axis=1, keepdims=True)
        normals = np.where(n > 1e-9, file_normals / np.maximum(n, 1e-12), normals)
    return Mesh(V, F, normals, vcol, uv, tex, path)


def _texpose_glb_geometry(path: Path, rec: dict) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The one mesh of a texpose GLB in the BOP frame (mm) with the file's normals: the scene graph's
    transform of the mesh, undone by the recorded node (the identity unless another tool moved it)."""
    node = np.asarray(rec.get("node_from_source"), dtype=np.float64)
    if node.shape != (4, 4) or abs(np.linalg.det(node[:3, :3])) < 1e-15:
        raise MeshError(f"{path}: asset.extras.texpose.node_from_source is not an invertible 4x4 matrix")
    scene = trimesh.load(path, process=False)
    nodes = list(scene.graph.nodes_geometry) if isinstance(scene, trimesh.Scene) else []
    if len(nodes) != 1:
        raise MeshError(f"{path}: a texpose GLB holds one mesh, this one {len(nodes)}")
    T_world, gname = scene.graph[nodes[0]]
    tm = scene.geometry[gname]
    normals = np.asarray(tm.vertex_normals, dtype=np.float64)  # the file's, when it has them (copy() drops them)
    M = np.linalg.inv(node) @ np.asarray(T_world, dtype=np.float64)
    if not np.allclose(M, np.eye(4), atol=1e-12):
        tm.apply_transform(M)
        normals = np.asarray(tm.vertex_normals, dtype=np.float64)
    return tm, normals


def gltf_texpose_record(path: str | Path) -> dict | None:
    """``asset.extras.texpose`` of a GLB / glTF written by texpose (its frame, units and node matrix), else
    None. The JSON chunk of a GLB: 12-byte header, then chunk length, type ``JSON``, the text."""
    import json
    import struct

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        return None
    try:
        if suffix == ".gltf":
            tree = json.loads(path.read_text())
        else:
            with open(path, "rb") as f:
                magic, _, _ = struct.unpack("<4sII", f.read(12))
                n, kind = struct.unpack("<I4s", f.read(8))
                if magic != b"glTF" or kind != b"JSON":
                    raise MeshError(f"{path}: not a binary glTF (magic {magic!r}, first chunk {kind!r})")
                tree = json.loads(f.read(n))
    except (OSError, ValueError, struct.error) as e:
        raise MeshError(f"{path}: cannot read the glTF header ({type(e).__name__}: {e})") from e
    rec = (tree.get("asset") or {}).get("extras", {})
    return rec.get("texpose") if isinstance(rec, dict) and isinstance(rec.get("texpose"), dict) else None


def _file_vertex_normals(tm: trimesh.Trimesh) -> np.ndarray | None:
    """Normals stored in the file (PLY nx/ny/nz), when trimesh kept them."""
    raw = tm.metadata.get("_ply_raw") if hasattr(tm, "metadata") else None
    if raw is not None and "vertex" in raw:
        data = raw["vertex"]["data"]
        names = data.keys() if isinstance(data, dict) else (data.dtype.names or ())
        if {"nx", "ny", "nz"} <= set(names):
            return np.stack([np.asarray(data[k]).reshape(-1) for k in ("nx", "ny", "nz")], 1).astype(np.float64)
    return None
