"""Exact per-pixel ray casting of posed meshes with embree (trimesh + embreex).

Rays go through pixel centres (OpenCV convention). Casting happens in each
model's own frame, so the BVH of a mesh is built once and reused for every pose.
Several objects are z-buffered by comparing their per-pixel depths.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from .camera import pixel_rays, project_model
from .conventions import split_T
from .mesh import Mesh


@dataclass
class GBuffer:
    """Per-pixel surface attributes of one object (H, W) image.

    hit (H, W) bool; depth (H, W) float64 mm along the camera z (0 where no hit);
    face (H, W) int64 (-1 where no hit); bary (H, W, 3); xyz_m (H, W, 3) model
    coordinates in mm; normal_c (H, W, 3) interpolated unit normals in the camera
    frame; color (H, W, 3) float32 in [0, 1] (vertex colours or texture).
    """

    hit: np.ndarray
    depth: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    xyz_m: np.ndarray
    normal_c: np.ndarray
    color: np.ndarray


class MeshRaycaster:
    """Embree ray caster for one mesh; reuse it across poses and cameras."""

    def __init__(self, mesh: Mesh):
        self.mesh = mesh
        # embree works in float32: cast in the model frame, where coordinates are small.
        self._tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        self._isect = RayMeshIntersector(self._tm)

    def first_hits(self, origins: np.ndarray, dirs: np.ndarray):
        """First hit per ray. Returns (ray index (K,), face (K,), location (K, 3))."""
        if len(origins) == 0:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3))
        tri, ray, loc = self._isect.intersects_id(origins, dirs, multiple_hits=False,
                                                  return_locations=True)
        return np.asarray(ray), np.asarray(tri), np.asarray(loc, dtype=np.float64)

    @property
    def hull_vertices(self) -> np.ndarray:
        """The vertices of the model's convex hull (K, 3): its projection bounds the model's, at a
        fraction of the cost of projecting every vertex."""
        if getattr(self, "_hull", None) is None:
            try:
                self._hull = np.asarray(self._tm.convex_hull.vertices, dtype=np.float64)
            except Exception:  # degenerate (flat) models: every vertex
                self._hull = np.asarray(self.mesh.vertices, dtype=np.float64)
        return self._hull

    def pixel_window(self, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
                     margin: int = 2) -> tuple[int, int, int, int] | None:
        """Pixel box (u0, v0, u1, v1) exclusive that contains the projected model,
        or None when it is entirely out of view / behind the camera."""
        R, t = split_T(T_m2c)
        V = self.hull_vertices
        z = V @ R[2] + t[2]
        if (z <= 1e-6).all():
            return None
        if (z <= 1e-6).any():  # straddles the camera plane: test every pixel
            return 0, 0, width, height
        uv = project_model(V, T_m2c, cam_K)
        u0 = max(int(np.floor(uv[:, 0].min())) - margin, 0)
        v0 = max(int(np.floor(uv[:, 1].min())) - margin, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + margin + 1, width)
        v1 = min(int(np.ceil(uv[:, 1].max())) + margin + 1, height)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, v0, u1, v1

    def render_window(self, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
                      with_color: bool = True) -> tuple[tuple[int, int, int, int], GBuffer] | None:
        """G-buffer of only the pixel window (u0, v0, u1, v1) that the object can cover.

        Returns (window, GBuffer of shape (v1 - v0, u1 - u0)), or None when out of view.
        """
        win = self.pixel_window(T_m2c, cam_K, height, width)
        if win is None:
            return None
        u0, v0, u1, v1 = win
        h, w = v1 - v0, u1 - u0
        gb = _empty_gbuffer(h, w)
        # rays for the window only: shift the principal point into it
        K = np.array(cam_K, dtype=np.float64).reshape(3, 3).copy()
        K[0, 2] -= u0
        K[1, 2] -= v0
        o, d = pixel_rays(K, h, w, T_m2c)
        ray, face, loc = self.first_hits(o, d)
        if len(ray) == 0:
            return win, gb
        R, t = split_T(T_m2c)
        rr, cc = ray // w, ray % w
        tris = self.mesh.vertices[self.mesh.faces[face]]
        bary = trimesh.triangles.points_to_barycentric(tris, loc)
        gb.hit[rr, cc] = True
        gb.face[rr, cc] = face
        gb.bary[rr, cc] = bary
        gb.xyz_m[rr, cc] = loc
        gb.depth[rr, cc] = loc @ R[2] + t[2]
        gb.normal_c[rr, cc] = self.mesh.normals_at(face, bary) @ R.T
        if with_color:
            gb.color[rr, cc] = self.mesh.colors_at(face, bary)
        return win, gb

    def silhouette(self, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int) -> np.ndarray:
        """(height, width) bool: the pixels whose centre ray hits the mesh (an any-hit query: no
        surface attributes, several times cheaper than :meth:`render`)."""
        out = np.zeros((height, width), bool)
        win = self.pixel_window(T_m2c, cam_K, height, width)
        if win is None:
            return out
        u0, v0, u1, v1 = win
        K = np.array(cam_K, dtype=np.float64).reshape(3, 3).copy()
        K[0, 2] -= u0
        K[1, 2] -= v0
        o, d = pixel_rays(K, v1 - v0, u1 - u0, T_m2c)
        out[v0:v1, u0:u1] = np.asarray(self._isect.intersects_any(o, d)).reshape(v1 - v0, u1 - u0)
        return out

    def render(self, T_m2c: np.ndarray, cam_K: np.ndarray, height: int, width: int,
               with_color: bool = True) -> GBuffer:
        """G-buffer of the mesh at pose T_m2c (mm) seen by cam_K at (height, width)."""
        full = _empty_gbuffer(height, width)
        res = self.render_window(T_m2c, cam_K, height, width, with_color)
        if res is not None:
            (u0, v0, u1, v1), gb = res
            for name in ("hit", "depth", "face", "bary", "xyz_m", "normal_c", "color"):
                getattr(full, name)[v0:v1, u0:u1] = getattr(gb, name)
        return full


def _empty_gbuffer(h: int, w: int) -> GBuffer:
    return GBuffer(hit=np.zeros((h, w), bool), depth=np.zeros((h, w)), face=np.full((h, w), -1, np.int64),
                   bary=np.zeros((h, w, 3)), xyz_m=np.zeros((h, w, 3)), normal_c=np.zeros((h, w, 3)),
                   color=np.zeros((h, w, 3), np.float32))


@dataclass
class SceneRaycast:
    """Z-buffered ray cast of several posed objects.

    inst (H, W) int: index into the instance list, -1 for background;
    depth (H, W) mm of the nearest surface (0 for background);
    masks (N, H, W) bool: each object's full silhouette (mask/);
    masks_visib (N, H, W) bool: its visible part (mask_visib/);
    depth_per_object (N, H, W) mm: each object's own depth (0 where it misses).
    """

    inst: np.ndarray
    depth: np.ndarray
    masks: np.ndarray
    masks_visib: np.ndarray
    gbuffers: list[GBuffer]
    depth_per_object: np.ndarray | None = None


def raycast_scene(casters: list[MeshRaycaster], T_m2c_list: list[np.ndarray], cam_K: np.ndarray,
                  height: int, width: int, with_color: bool = False,
                  keep_gbuffers: bool = False) -> SceneRaycast:
    """Ray cast each object alone (in its window), then z-buffer them: one BVH per model.

    ``gbuffers`` of the result holds full-image G-buffers only with ``keep_gbuffers``.
    """
    n = len(casters)
    depth_stack = np.full((max(n, 1), height, width), np.inf)
    masks = np.zeros((n, height, width), bool)
    gbs = []
    for i, (c, T) in enumerate(zip(casters, T_m2c_list)):
        res = c.render_window(T, cam_K, height, width, with_color=with_color)
        if res is not None:
            (u0, v0, u1, v1), gb = res
            masks[i, v0:v1, u0:u1] = gb.hit
            depth_stack[i, v0:v1, u0:u1][gb.hit] = gb.depth[gb.hit]
        if keep_gbuffers:
            gbs.append(c.render(T, cam_K, height, width, with_color=with_color))
    nearest = depth_stack.argmin(0)
    any_hit = np.isfinite(depth_stack).any(0)
    inst = np.where(any_hit, nearest, -1)
    masks_visib = np.stack([inst == i for i in range(n)]) if n else masks.copy()
    depth = np.where(any_hit, depth_stack.min(0), 0.0)
    return SceneRaycast(inst=inst, depth=depth, masks=masks, masks_visib=masks_visib, gbuffers=gbs,
                        depth_per_object=np.where(np.isfinite(depth_stack[:n]), depth_stack[:n], 0.0))
