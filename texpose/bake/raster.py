"""Texel rasterisation of a UV atlas: every texel centre inside a chart -> face,
barycentrics, surface point and normal (a vectorised edge-function rasteriser
over each triangle's texel bounding box; exact texel-centre coverage)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .unwrap import UVAtlas


@dataclass
class TexelSamples:
    """Surface samples at the covered texel centres of a (size, size) grid.

    index (K,) flat texel index (row-major, row 0 at the top = v = 1); face (K,);
    bary (K, 3); xyz_m (K, 3) mm; normal_m (K, 3) unit interpolated normals.
    """

    size: int
    index: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    xyz_m: np.ndarray
    normal_m: np.ndarray

    def mask(self) -> np.ndarray:
        """(size, size) bool: texels whose centre lies in a chart."""
        m = np.zeros(self.size * self.size, bool)
        m[self.index] = True
        return m.reshape(self.size, self.size)


def rasterise_uv(px: np.ndarray, faces: np.ndarray, size: int, chunk: int = 1 << 21):
    """Texel-centre rasterisation of 2D triangles.

    px (V, 2) continuous image coordinates (texel (i, j) centred at (j + 0.5, i + 0.5));
    faces (F, 3). Returns face (size, size) int32 (-1 outside) and bary (size, size, 3)
    float32 (4096^2 grids: 270 MB). Where triangles share an edge the later one wins
    (both give the same point).
    """
    face_img = np.full(size * size, -1, np.int32)
    bary_img = np.zeros((size * size, 3), np.float32)
    tri = px[faces]  # (F, 3, 2)
    lo = np.clip(np.ceil(tri.min(1) - 0.5), 0, size).astype(np.int64)  # first texel index inside the box
    hi = np.clip(np.floor(tri.max(1) - 0.5), -1, size - 1).astype(np.int64)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    cnt = nx * ny
    x0, y0 = tri[:, 0, 0], tri[:, 0, 1]
    x1, y1 = tri[:, 1, 0], tri[:, 1, 1]
    x2, y2 = tri[:, 2, 0], tri[:, 2, 1]
    det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
    valid = np.abs(det) > 1e-12
    cnt = np.where(valid, cnt, 0)
    inv = np.where(valid, 1.0 / np.where(valid, det, 1.0), 0.0)
    # barycentrics as affine functions of the texel centre: w = A q + c, per face
    ax0, ay0 = (y1 - y2) * inv, (x2 - x1) * inv
    ax1, ay1 = (y2 - y0) * inv, (x0 - x2) * inv
    # evaluated at texel (jx, iy) relative to the box corner lo: q = lo + 0.5 + (dx, dy)
    qx0, qy0 = lo[:, 0] + 0.5 - x2, lo[:, 1] + 0.5 - y2
    c0 = ax0 * qx0 + ay0 * qy0
    c1 = ax1 * qx0 + ay1 * qy0
    csum = np.cumsum(cnt)
    start = 0
    while start < len(faces):
        # a chunk of faces with about `chunk` candidate texels
        stop = int(np.searchsorted(csum, (csum[start - 1] if start else 0) + chunk, side="right"))
        stop = max(stop, start + 1)
        sel = np.arange(start, min(stop, len(faces)))
        c = cnt[sel]
        n = int(c.sum())
        start = stop
        if n == 0:
            continue
        f = np.repeat(sel, c)
        local = np.arange(n) - np.repeat(np.cumsum(c) - c, c)
        nxf = nx[f]
        dy = local // nxf
        dx = local - dy * nxf
        w0 = c0[f] + ax0[f] * dx + ay0[f] * dy
        w1 = c1[f] + ax1[f] * dx + ay1[f] * dy
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        fi = f[inside]
        idx = (lo[fi, 1] + dy[inside]) * size + lo[fi, 0] + dx[inside]
        face_img[idx] = fi
        bary_img[idx] = np.stack([w0[inside], w1[inside], w2[inside]], 1)
    return face_img.reshape(size, size), bary_img.reshape(size, size, 3)


def rasterise_atlas(atlas: UVAtlas, supersample: int = 1) -> TexelSamples:
    """Surface samples at the texel centres of the atlas grid refined ``supersample``
    times per axis ((size * s)^2 texels; see :func:`downsample_index`)."""
    size = atlas.size * int(supersample)
    face_img, bary_img = rasterise_uv(atlas.uv_pixels(size), atlas.faces, size)
    index = np.flatnonzero(face_img.reshape(-1) >= 0)
    face = face_img.reshape(-1)[index].astype(np.int64)
    bary = np.clip(bary_img.reshape(-1, 3)[index].astype(np.float64), 0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    corners = atlas.faces[face]
    xyz = np.einsum("nk,nkc->nc", bary, atlas.vertices[corners])
    nrm = np.einsum("nk,nkc->nc", bary, atlas.normals[corners])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return TexelSamples(size, index, face, bary, xyz, nrm)


def downsample_index(index: np.ndarray, size: int, factor: int) -> np.ndarray:
    """Flat texel index on the (size, size) grid -> index on the (size / factor)^2 grid."""
    i, j = index // size, index % size
    return (i // factor) * (size // factor) + j // factor
