"""Bake a radiance field into a UV atlas and export the textured mesh.

Pipeline: clean -> unwrap (xatlas, child process) -> rasterise texel centres
(supersampled) -> query the field at the surface points in batches -> CAD colour
(or nearest seen colour) where no training view saw the point -> downsample ->
fill gutters (nearest copy in a padding + 2 px band, push-pull beyond) -> export.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, Sequence, Union

import numpy as np
from tqdm import tqdm

from ..geometry.mesh import Mesh
from .clean import CleanMesh, clean_mesh
from .export import (TexturedMesh, export_bop_ply, export_glb, export_obj, export_texture, export_vertex_color_ply,
                     model_info_for, write_model_info)
from .fill import fill_atlas
from .raster import TexelSamples, downsample_index, rasterise_atlas
from .unwrap import UnwrapConfig, UVAtlas, unwrap
from .views import TrainingView, coverage_from_views, resolution_from_views

log = logging.getLogger(__name__)


class BakeError(RuntimeError):
    """The field or the coverage gave unusable values."""


#: atlas sides (texels) a bake accepts: below 16 no chart holds a texel; above 16384 the supersampled
#: texel grid and the field's queries need tens of GiB (100000: a 149 GiB array)
MIN_RESOLUTION, MAX_RESOLUTION = 16, 16384


def resolution_problem(res) -> str | None:
    """Why ``res`` is no atlas side (None: it is one)."""
    if isinstance(res, bool) or not isinstance(res, (int, np.integer)):
        return f"{res!r} is not an integer number of texels"
    if not MIN_RESOLUTION <= res <= MAX_RESOLUTION:
        return f"{res} is outside {MIN_RESOLUTION} .. {MAX_RESOLUTION} texels"
    return None


def check_resolution(res, where: str = "resolution") -> int:
    """``res`` if it is an atlas side a bake accepts, else a :class:`BakeError` saying the limits."""
    why = resolution_problem(res)
    if why is not None:
        raise BakeError(f"{where}: {why} (the atlas side; leave it unset to take it from the training images' "
                        f"pixel footprint)")
    return int(res)


def check_not_blank(atlas: np.ndarray, where: Path) -> None:
    """A baked atlas that is all one colour (black, usually) means the field learned nothing."""
    a = np.asarray(atlas, dtype=np.float32) / (255.0 if atlas.dtype == np.uint8 else 1.0)
    if a.std() < 2e-3 or a.mean() < 0.01:
        raise BakeError(f"{where}: the baked texture is blank (mean {a.mean():.3f}, std {a.std():.4f}): "
                        f"the field did not learn the object's appearance; check poses and masks")


class RadianceQuery(Protocol):
    """Static radiance of a texture field at surface points.

    points_m (N, 3) mm, model frame; normals_m (N, 3) unit outward normals;
    returns (N, 3) float RGB in [0, 1] (a neural field may look along -normal).
    """

    def __call__(self, points_m: np.ndarray, normals_m: np.ndarray) -> np.ndarray: ...


#: coverage: a callback (points_m, normals_m) -> (N,) bool, a per-vertex array of
#: the *input* mesh (bool or [0, 1], interpolated, > 0.5 counts as seen), or views.
Coverage = Union[Callable[[np.ndarray, np.ndarray], np.ndarray], np.ndarray, Sequence[TrainingView]]


EXPORT_FORMATS = ("obj", "glb", "ply", "usd", "vc_ply", "models_info")


@dataclass
class BakeConfig:
    """Options of :func:`bake_texture` / :func:`bake_field`.

    resolution: atlas side; None (default) = from the views' pixel footprint times
    ``texel_oversample`` (:func:`resolution_from_views`), 1024 without views.
    padding: texels between charts (overrides unwrap.padding). supersample: texel
    grid refinement per axis. unseen: 'cad' (CAD
    colours: vertex colours, texture, else grey) or 'nearest' (colour of the
    nearest seen surface point). supersample_mode: 'full' queries every sub-texel
    (a box-filtered texture); 'edges' queries texels wholly inside a chart once, at
    the mean of their sub-texel points, and supersamples only the chart borders
    (about 3.7x fewer field queries at 2x; the default: a learned field's 1024^2 bake of the LM-O
    duck took 53 s 'full' vs 17 s 'edges' on one thread, atlases 59.9 dB apart).
    formats: any of obj, glb, ply (BOP textured), usd (.usda beside the PNG + packaged .usdz),
    vc_ply (vertex colours; written as obj_XXXXXX_vc.ply), models_info.
    """

    resolution: int | None = None
    texel_oversample: float = 2.0
    padding: int = 4
    supersample: int = 2
    supersample_mode: str = "edges"
    fill_band_extra_px: int = 2
    batch_size: int = 1 << 16
    unseen: str = "cad"
    merge_tol_mm: float = 1e-5
    sharp_angle_deg: float | None = 60.0
    unwrap: UnwrapConfig = field(default_factory=UnwrapConfig)
    formats: tuple[str, ...] = EXPORT_FORMATS
    glb_frame: str = "gltf"   # gltf: metres, +Y up (the spec); bop: mm, BOP axes
    progress: bool = True


@dataclass
class BakedTexture:
    """Result of :func:`bake_texture`: the textured mesh, the cleaned mesh it was
    cut from, the atlas and per-texel masks (size, size): ``chart`` (texel centre in
    a chart), ``seen`` (fraction of its samples some view saw)."""

    textured: TexturedMesh
    clean: CleanMesh
    atlas: UVAtlas
    chart_mask: np.ndarray
    seen_fraction: np.ndarray
    timings: dict
    stats: dict


@dataclass
class BakeResult:
    """Result of :func:`bake_field`: the bake plus the written files by format."""

    baked: BakedTexture
    files: dict[str, list[Path]]
    timings: dict
    stats: dict


@dataclass
class _Points:
    """Surface points to query: xyz_m, normal_m (K, 3), face (K,), bary (K, 3),
    texel (K,) flat index in the final atlas, weight (K,) sub-texels they stand for."""

    xyz_m: np.ndarray
    normal_m: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    texel: np.ndarray
    weight: np.ndarray


def _bake_points(samples: TexelSamples, size: int, ss: int, mode: str) -> _Points:
    texel = downsample_index(samples.index, size * ss, ss) if ss > 1 else samples.index
    w = np.ones(len(texel), np.float64)
    if mode == "full" or ss == 1:
        return _Points(samples.xyz_m, samples.normal_m, samples.face, samples.bary, texel, w)
    cnt = np.bincount(texel, minlength=size * size)
    inner = cnt[texel] == ss * ss  # every sub-texel in a chart: one query at their mean
    tex_in = texel[inner]
    uniq, first, inv = np.unique(tex_in, return_index=True, return_inverse=True)
    mean = lambda a: np.stack([np.bincount(inv, a[:, c]) for c in range(a.shape[1])], 1) / (ss * ss)  # noqa: E731
    xyz = mean(samples.xyz_m[inner])
    nrm = mean(samples.normal_m[inner])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    sel_in = np.flatnonzero(inner)[first]  # a representative sub-texel for face / barycentrics (CAD colour)
    edge = ~inner
    return _Points(np.vstack([samples.xyz_m[edge], xyz]), np.vstack([samples.normal_m[edge], nrm]),
                   np.concatenate([samples.face[edge], samples.face[sel_in]]),
                   np.vstack([samples.bary[edge], samples.bary[sel_in]]),
                   np.concatenate([texel[edge], uniq]),
                   np.concatenate([w[edge], np.full(len(uniq), float(ss * ss))]))


def _coverage_values(coverage: Coverage | None, mesh_in: Mesh, clean: CleanMesh, atlas: UVAtlas,
                     samples: _Points) -> np.ndarray | None:
    """(K,) bool per sample: seen by some training view (None: everything seen)."""
    if coverage is None:
        return None
    if isinstance(coverage, np.ndarray):
        c = np.asarray(coverage, np.float64).reshape(-1)
        if len(c) != len(mesh_in.vertices):
            raise BakeError(f"coverage array has {len(c)} values for {len(mesh_in.vertices)} vertices")
        cv = c[clean.source_vertex[atlas.vmapping]]  # per atlas vertex
        return np.einsum("nk,nk->n", samples.bary, cv[atlas.faces[samples.face]]) > 0.5
    if callable(coverage):
        fn = coverage
    else:
        fn = coverage_from_views(mesh_in, list(coverage))
    out = np.empty(len(samples.face), bool)
    step = 1 << 18
    for i in range(0, len(out), step):
        out[i:i + step] = np.asarray(fn(samples.xyz_m[i:i + step], samples.normal_m[i:i + step])).reshape(-1) > 0.5
    return out


def query_field(query: RadianceQuery, points_m: np.ndarray, normals_m: np.ndarray, batch_size: int = 1 << 16,
                progress: bool = False) -> np.ndarray:
    """(N, 3) float32 field colours, queried in batches, checked and clipped to [0, 1]."""
    out = np.empty((len(points_m), 3), np.float32)
    starts = range(0, len(points_m), batch_size)
    for i in tqdm(starts, desc="query field", disable=not progress, leave=False):
        c = np.asarray(query(points_m[i:i + batch_size], normals_m[i:i + batch_size]), dtype=np.float32)
        n = min(batch_size, len(points_m) - i)
        if c.shape != (n, 3):
            raise BakeError(f"radiance query returned shape {c.shape} for {n} points (expected ({n}, 3))")
        if not np.isfinite(c).all():
            raise BakeError(f"radiance query returned NaN/inf for {int((~np.isfinite(c)).any(1).sum())} points")
        out[i:i + n] = np.clip(c, 0.0, 1.0)
    return out


def bake_texture(mesh: Mesh, query: RadianceQuery, cfg: BakeConfig | None = None,
                 coverage: Coverage | None = None, views: Sequence[TrainingView] | None = None) -> BakedTexture:
    """Bake ``query`` into a UV atlas of the cleaned ``mesh`` (no files written).

    ``views`` set the default resolution (pixel footprint) and, when ``coverage``
    is None, the coverage too. Texels no view saw get the CAD colour
    (``cfg.unseen='cad'``) or the nearest seen colour ('nearest').
    """
    cfg = cfg or BakeConfig()
    if cfg.unseen not in ("cad", "nearest"):
        raise ValueError(f"BakeConfig.unseen must be 'cad' or 'nearest', not {cfg.unseen!r}")
    if cfg.supersample_mode not in ("full", "edges"):
        raise ValueError(f"BakeConfig.supersample_mode must be 'full' or 'edges', not {cfg.supersample_mode!r}")
    if cfg.resolution is not None:  # before any work
        check_resolution(cfg.resolution, "bake resolution")
    if coverage is None and views:
        coverage = list(views)
    t = {}
    t0 = time.perf_counter()
    clean = clean_mesh(mesh, cfg.merge_tol_mm, cfg.sharp_angle_deg)
    res = cfg.resolution
    if res is None:
        res = resolution_from_views(clean.mesh, views, cfg.texel_oversample) if views else 1024
    ucfg = UnwrapConfig(**{**cfg.unwrap.__dict__, "resolution": int(res), "padding": cfg.padding})
    t["clean"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    atlas = unwrap(clean.mesh, ucfg)
    t["unwrap"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ss = int(cfg.supersample)
    S = atlas.size
    sub = rasterise_atlas(atlas, ss)
    if len(sub.index) == 0:
        raise BakeError(f"{mesh.path or 'mesh'}: no texel falls inside a chart (resolution {res} too small?)")
    samples = _bake_points(sub, S, ss, cfg.supersample_mode)
    del sub
    t["rasterise"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    seen = _coverage_values(coverage, mesh, clean, atlas, samples)
    t["coverage"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    K = len(samples.texel)
    todo = np.arange(K) if seen is None else np.flatnonzero(seen)
    colors = np.empty((K, 3), np.float32)
    colors[todo] = query_field(query, samples.xyz_m[todo], samples.normal_m[todo], cfg.batch_size, cfg.progress)
    t["query"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if seen is not None and not seen.all():
        unseen = np.flatnonzero(~seen)
        if cfg.unseen == "nearest" and seen.any():
            from scipy.spatial import cKDTree

            _, nn = cKDTree(samples.xyz_m[todo]).query(samples.xyz_m[unseen])
            colors[unseen] = colors[todo[nn]]
        else:
            if not seen.any():
                log.warning("%s: no texel was seen by any view: the texture is the CAD colour",
                            mesh.path or "mesh")
            # atlas face k is cleaned face k (unwrap checks the order), and barycentrics
            # of a cleaned face hold on its source face (corner order kept)
            colors[unseen] = mesh.colors_at(clean.source_face[samples.face[unseen]], samples.bary[unseen])
    # downsample: weighted mean of the covered sub-texels of each texel
    idx, w = samples.texel, samples.weight
    cnt = np.bincount(idx, w, minlength=S * S)
    img = np.stack([np.bincount(idx, w * colors[:, c], minlength=S * S) for c in range(3)], 1)
    chart = cnt > 0
    img[chart] /= cnt[chart, None]
    img = img.astype(np.float32)
    seen_frac = np.ones(S * S, np.float32) if seen is None else \
        (np.bincount(idx, w * seen, minlength=S * S) / np.maximum(cnt, 1e-12)).astype(np.float32)
    chart = chart.reshape(S, S)
    img = fill_atlas(img.reshape(S, S, 3), chart, band_px=cfg.padding + cfg.fill_band_extra_px)
    tex = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    t["fill"] = time.perf_counter() - t0
    textured = TexturedMesh(atlas.vertices, atlas.faces, atlas.normals, atlas.uv, tex)
    stats = dict(resolution=S, supersample=ss, faces=len(atlas.faces), atlas_vertices=len(atlas.vertices),
                 charts=atlas.chart_count, xatlas_utilization=atlas.utilization, unwrap_attempts=atlas.attempts,
                 chart_texels=int(chart.sum()), queried_points=len(todo),
                 seen_fraction=float(1.0 if seen is None else seen.mean()),
                 merged_vertices=clean.n_merged, dropped_faces=clean.n_dropped_faces, split_vertices=clean.n_split,
                 unwrap=atlas.stats)
    return BakedTexture(textured, clean, atlas, chart, seen_frac.reshape(S, S), t, stats)


def export_baked(baked: BakedTexture, out_dir: str | Path, obj_id: int,
                 formats: Sequence[str] = EXPORT_FORMATS, glb_frame: str = "gltf") -> dict[str, list[Path]]:
    """Write OUT/obj_{obj_id:06d}.{obj,mtl,png,glb,ply,usda,usdz}, obj_XXXXXX_vc.ply and the
    models_info.json entry. Returns the paths by format."""
    out = Path(out_dir)
    stem = f"obj_{obj_id:06d}"
    png = f"{stem}.png"
    tm = baked.textured
    files: dict[str, list[Path]] = {}
    unknown = set(formats) - set(EXPORT_FORMATS)
    if unknown:
        raise ValueError(f"unknown export formats {sorted(unknown)}")
    if "obj" in formats:
        files["obj"] = export_obj(tm, out / f"{stem}.obj", png)
    if "ply" in formats:
        files["ply"] = [export_bop_ply(tm, out / f"{stem}.ply", png)]
        if "obj" not in formats:
            files["ply"].append(export_texture(tm, out / png))
    if "usd" in formats:
        from .usd import export_usd

        if not {"obj", "ply"} & set(formats):  # they write the PNG the layer refers to
            export_texture(tm, out / png)
        files["usd"] = export_usd(tm, out / f"{stem}.usda", png, out / f"{stem}.usdz")
    if "glb" in formats:
        files["glb"] = [export_glb(tm, out / f"{stem}.glb", glb_frame, extras={"obj_id": int(obj_id)})]
    if "vc_ply" in formats:
        cm = baked.clean.mesh
        # per cleaned vertex: mean of the atlas colours at its seam copies
        vc_atlas = tm.vertex_colors()
        vm = baked.atlas.vmapping
        cnt = np.bincount(vm, minlength=len(cm.vertices))
        vc = np.stack([np.bincount(vm, vc_atlas[:, c], minlength=len(cm.vertices)) for c in range(3)], 1)
        vc /= np.maximum(cnt, 1)[:, None]
        files["vc_ply"] = [export_vertex_color_ply(cm.vertices, cm.faces, cm.vertex_normals, vc,
                                                   out / f"{stem}_vc.ply")]
    if "models_info" in formats:
        files["models_info"] = [write_model_info(out / "models_info.json", model_info_for(obj_id, tm.vertices))]
    return files


def bake_field(mesh: Mesh, query: RadianceQuery, cfg: BakeConfig, out_dir: str | Path, obj_id: int,
               coverage: Coverage | None = None, views: Sequence[TrainingView] | None = None) -> BakeResult:
    """Bake ``query`` on ``mesh`` and export every format in ``cfg.formats`` to
    ``out_dir`` (see :func:`bake_texture` and :func:`export_baked`)."""
    baked = bake_texture(mesh, query, cfg, coverage=coverage, views=views)
    t0 = time.perf_counter()
    files = export_baked(baked, out_dir, obj_id, cfg.formats, cfg.glb_frame)
    timings = dict(baked.timings, export=time.perf_counter() - t0)
    timings["total"] = float(sum(timings.values()))
    return BakeResult(baked, files, timings, baked.stats)
